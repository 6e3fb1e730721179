"""What nmcompare checks and measures: tangent frames against the OpenGL reference
(`validate`, `raster`), hard cases (`stress`), energy (`furnace`) and error against time
(`bench`)."""
