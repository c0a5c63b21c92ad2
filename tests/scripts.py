"""Loading the repository's scripts (``examples/``, ``benchmarks/``) as modules, for their tests."""

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parents[1]


def load_script(relpath: str) -> ModuleType:
    """Import ``ROOT / relpath`` afresh as module ``<stem>_script``.

    The module is registered in ``sys.modules`` (dataclasses resolve their module there).
    """
    path = ROOT / relpath
    name = f"{path.stem}_script"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module
