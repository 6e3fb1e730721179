# A panel whose right half mirrors the left half's UVs (u runs right-to-left there), the
# way symmetric models are usually unwrapped. MikkTSpace gives the right half w = -1.
# Mitsuba 3.9.1's normalmap frame has no handedness and reads green upside down there;
# `nmcompare validate scenes/mirrored.yaml` shows where and by how much.
name: mirrored
camera:
  origin: [0.0, 0.4, 4.2]
  target: [0.0, 0.0, 0.0]
  up: [0.0, 1.0, 0.0]
  fov: 45
  width: 640
  height: 400
render:
  spp: 64
  seed: 0
  max_depth: auto
objects:
  - mesh: ../meshes/mirrored_panel.obj
    albedo: ../textures/cube_diffuse.png
    normal_map: ../textures/cube_normal.png
    normal_convention: opengl
    tangents: mikktspace
lights:
  - {type: directional, direction: [0.3, -1.0, -0.6], irradiance: [2.0, 2.0, 2.0]}
  - {type: point, position: [0.0, 1.5, 2.5], intensity: [6.0, 6.0, 6.0]}
  - {type: constant, radiance: [0.03, 0.03, 0.03]}
modes: [flat, no_tangent, mitsuba, tbn]
