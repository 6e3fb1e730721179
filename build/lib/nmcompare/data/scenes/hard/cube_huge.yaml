# The lab's cube scaled by 10000, camera and lights with it: tangents, frames and clip
# planes must not depend on the scene's absolute size.
name: cube_huge
camera:
  origin: [30000.0, 25000.0, 40000.0]
  target: [0.0, 0.0, 0.0]
  fov: 40
  width: 256
  height: 256
render: {spp: 16}
objects:
  - mesh: cube
    albedo: ../../textures/cube_diffuse.png
    normal_map: ../../textures/cube_normal.png
    transform: {scale: 10000}
lights:
  - {type: directional, direction: [-1.0, -1.0, -0.5], irradiance: [1.0, 1.0, 1.0]}
  - {type: constant, radiance: [0.05, 0.05, 0.05]}
