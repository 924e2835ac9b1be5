"""Open3D loads only when a reconstruction primitive runs (recon/open3d_lazy.py)."""

import subprocess
import sys


def _loads_open3d(code: str) -> bool:
    script = f"import sys\n{code}\nprint('open3d' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    return out.stdout.strip().splitlines()[-1] == "True"


def test_importing_the_library_leaves_open3d_unloaded():
    packages = ("data", "models", "losses", "recon", "pseudo", "eval", "tasks")
    assert not _loads_open3d("import " + ", ".join(f"mvsself.{p}" for p in packages))


def test_a_primitive_loads_open3d_when_it_runs():
    assert _loads_open3d(
        "from mvsself.recon.meshes import primitive\nassert len(primitive('box', (1.0, 2.0, 3.0)).vertices) == 8"
    )
