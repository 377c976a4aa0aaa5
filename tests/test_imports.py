"""Every module of the packages imports without a warning (``python -W error``, a fresh interpreter)."""

from __future__ import annotations

import importlib.util
import pkgutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("cbf_gym", "envs", "shields", "agents")
#: Modules of an optional extra: imported when the extra is installed (CI installs them all).
EXTRAS = {"cbf_gym.rl.rllib_env": "ray", "agents.rllib_agent": "ray"}


def _modules() -> list[str]:
    names = []
    for package in PACKAGES:
        names.append(package)
        for info in pkgutil.walk_packages([str(ROOT / package)], prefix=f"{package}."):
            names.append(info.name)
    return [n for n in names if n not in EXTRAS or importlib.util.find_spec(EXTRAS[n]) is not None]


def test_every_package_module_imports_without_a_warning():
    modules = _modules()
    assert "cbf_gym.rl.vec_env" in modules and "cbf_gym.rollout" in modules
    code = "import importlib\nfor name in %r:\n    importlib.import_module(name)\n" % modules
    done = subprocess.run([sys.executable, "-W", "error", "-c", code], cwd=ROOT, capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
