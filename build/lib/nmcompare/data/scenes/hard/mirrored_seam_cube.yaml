# Every face's right half mirrors its left half's UVs: mirror seams on all six faces.
name: mirrored_seam_cube
camera: {origin: [3.0, 2.5, 4.0], target: [0.0, 0.0, 0.0], fov: 40, width: 256, height: 256}
render: {spp: 16}
objects:
  - mesh: ../../meshes/mirrored_seam_cube.obj
    albedo: ../../textures/cube_diffuse.png
    normal_map: ../../textures/cube_normal.png
    tangents: mikktspace
lights:
  - {type: point, position: [2.0, 3.0, 2.0], intensity: [30.0, 30.0, 30.0]}
  - {type: directional, direction: [-1.0, -1.0, -0.5], irradiance: [1.0, 1.0, 1.0]}
