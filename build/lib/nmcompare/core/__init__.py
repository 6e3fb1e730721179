"""Foundations with no Mitsuba scene in them: the conventions (UV origin, green, handedness),
errors, meshes and tangents, metrics, the memory model, provenance, and the one place that
finds a usable libLLVM and imports Mitsuba (`llvm`, `backend`)."""
