"""fem-morph: finite-element design of shape-morphing thin sheets (FEniCSx / dolfinx 0.5.2)."""
import os
import sys

__version__ = "0.1.0"

# VTK's OpenGL library must be loaded before dolfinx's C++ module: in the other order, colour-
# mapped renders abort with std::bad_alloc (a shared-library clash seen with dolfinx 0.5.2 and
# the VTK 9.7 wheel). Loading it costs ~0.3 s; plotting.py falls back to rendering in a clean
# subprocess when dolfinx was imported first.
os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
VTK_LOADED_FIRST = False
if "dolfinx.cpp" not in sys.modules:
    try:
        import vtkmodules.vtkRenderingOpenGL2  # noqa: F401

        VTK_LOADED_FIRST = True
    except ImportError:  # pyvista is optional for the numerics
        pass
