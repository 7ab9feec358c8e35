"""fem-morph: finite-element design of shape-morphing thin sheets (FEniCSx / dolfinx 0.5.2)."""
__version__ = "0.1.0"
