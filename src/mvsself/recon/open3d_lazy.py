"""Open3D, imported when a reconstruction primitive first uses it, not when ``mvsself`` is imported.

Loading Open3D takes most of a second and needs system libraries (libusb-1.0 on Debian); the data,
models and losses never need it, so the modules of ``recon`` refer to it through ``o3d`` below.
"""

from __future__ import annotations

import importlib
from types import ModuleType


class _Open3D:
    _module: ModuleType | None = None

    def __getattr__(self, name: str):
        if _Open3D._module is None:
            try:
                _Open3D._module = importlib.import_module("open3d")
            except (ImportError, OSError) as error:
                raise ImportError(
                    f"Open3D could not be loaded ({error}); it is needed for meshes, ray casting, Poisson "
                    "surfaces and registration. Install the project (pip install -e .) and, on Debian, "
                    "apt-get install libusb-1.0-0"
                ) from error
        return getattr(_Open3D._module, name)


o3d = _Open3D()
