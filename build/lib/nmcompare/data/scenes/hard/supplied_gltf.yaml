# Tangents read from the file (glTF TANGENT, MikkTSpace-baked), mirrored right half.
name: supplied_gltf
camera: {origin: [0.0, 0.4, 4.2], target: [0.0, 0.0, 0.0], fov: 45, width: 320, height: 200}
render: {spp: 16}
objects:
  - mesh: ../../meshes/tangent_panel.gltf
    albedo: ../../textures/cube_diffuse.png
    normal_map: ../../textures/cube_normal.png
    tangents: supplied
lights:
  - {type: directional, direction: [0.3, -1.0, -0.6], irradiance: [2.0, 2.0, 2.0]}
