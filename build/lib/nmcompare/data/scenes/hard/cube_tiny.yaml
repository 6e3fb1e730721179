# The lab's cube scaled by 0.0001, camera and lights with it: tangents, frames and clip
# planes must not depend on the scene's absolute size.
name: cube_tiny
camera:
  origin: [0.00030000000000000003, 0.00025, 0.0004]
  target: [0.0, 0.0, 0.0]
  fov: 40
  width: 256
  height: 256
render: {spp: 16}
objects:
  - mesh: cube
    albedo: ../../textures/cube_diffuse.png
    normal_map: ../../textures/cube_normal.png
    transform: {scale: 0.0001}
lights:
  - {type: directional, direction: [-1.0, -1.0, -0.5], irradiance: [1.0, 1.0, 1.0]}
  - {type: constant, radiance: [0.05, 0.05, 0.05]}
