"""Files in and out: safe reads of files from strangers (`inputs`), mesh formats (`obj`,
`ply`, `gltf`, dispatched by `mesh_files`), their materials, textures, EXR, pictures, and
output folders committed as one set (`outputs`)."""
