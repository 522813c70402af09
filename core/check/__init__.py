"""Regression checks of a bake against a baseline (``goral check``): reading baselines,
measuring the drift of objects' radiance and of renders against tolerances, and writing
JUnit reports and heat maps. Plain numpy and OpenImageIO, never bpy, so the command line
parses its limits without loading Blender; addon/checking.py runs the bake."""
