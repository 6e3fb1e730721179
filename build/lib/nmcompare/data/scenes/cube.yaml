name: cube
camera:
  origin: [3.0, 2.5, 4.0]
  target: [0.0, 0.0, 0.0]
  up: [0.0, 1.0, 0.0]
  fov: 40            # degrees, horizontal
  width: 512
  height: 512
render:
  spp: 64
  seed: 0
  max_depth: auto    # or an integer; auto = what the scene calls for
objects:
  - mesh: cube       # built-in: cube, or a mesh file (.obj, .ply, .gltf, .glb)
    albedo: ../textures/cube_diffuse.png   # or [r, g, b]
    normal_map: ../textures/cube_normal.png # or [r, g, b], or a float .exr
    normal_convention: opengl                  # directx flips green
    tangents: vertex
lights:
  - {type: point, position: [2.0, 3.0, 2.0], intensity: [30.0, 30.0, 30.0]}
  - {type: directional, direction: [-1.0, -1.0, -0.5], irradiance: [1.0, 1.0, 1.0]}
  - {type: constant, radiance: [0.05, 0.05, 0.05]}
modes: [flat, no_tangent, mitsuba, tbn]
