# Hard case for tangent generation: meshes/degenerate_tri.obj (made by res/make_meshes.py).
# No image may contain NaN or Inf; tbn must still agree with the raster reference.
name: degenerate_tri
camera: {origin: [0.8, 0.9, 3.4], target: [0.0, 0.0, 0.1], fov: 50, width: 320, height: 256}
render: {spp: 16}
objects:
  - mesh: ../../meshes/degenerate_tri.obj
    albedo: ../../textures/cube_diffuse.png
    normal_map: ../../textures/cube_normal.png
    tangents: mikktspace
lights:
  - {type: directional, direction: [-0.3, -0.6, -1.0], irradiance: [2.0, 2.0, 2.0]}
  - {type: constant, radiance: [0.05, 0.05, 0.05]}
