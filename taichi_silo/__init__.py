"""taichi_silo: a Taichi DEM simulator of grains settling in a vertical tube (the granary / Janssen effect).

Importing the package does not initialise Taichi; ``taichi_silo.runtime.init`` does, once per run.
"""
__version__ = "0.1.0"
