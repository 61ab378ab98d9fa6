"""Woodscan's core: the finished-wood BRDF, synthetic wood, the LED-orbit simulator
and the symmetry fitter (Savva 2017, Algorithm 1). Pure Python + NumPy; never bpy."""

__version__ = "0.1.0"
