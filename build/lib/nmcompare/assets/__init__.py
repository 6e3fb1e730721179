"""Real assets: one mesh file validated with no scene file (`asset`), and a library of them,
one isolated process per asset, locally or on Dask (`library`)."""
