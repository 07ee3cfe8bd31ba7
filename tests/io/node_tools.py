"""Node.js checks for the tests: three.js (what a web viewer plays) and the Khronos glTF validator.

The npm packages live in ``.ci/node/node_modules`` (``.ci/run`` installs them; git ignores the
folder) or in ``$TORCHRETARGET_NODE_MODULES``. A test skips only when ``node`` itself is absent; with
node present and the packages missing it fails and says how to install them.
"""
from __future__ import annotations

import json
import os
import pathlib
import shutil
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
JS = pathlib.Path(__file__).resolve().parent / "js"
MODULES = pathlib.Path(os.environ.get("TORCHRETARGET_NODE_MODULES", ROOT / ".ci" / "node" / "node_modules"))
INSTALL = "npm install --prefix .ci/node three@0.187.0 gltf-validator@2.0.0-dev.3.10"


def node_modules(package: str) -> pathlib.Path:
    if shutil.which("node") is None:
        pytest.skip("node (Node.js) is not installed: the three.js and glTF-validator checks need it")
    if not (MODULES / package).is_dir():
        pytest.fail(f"{MODULES / package} is missing; install it with `{INSTALL}` (as .ci/run does)")
    return MODULES


def run_js(script: str, *args, package: str) -> dict:
    modules = node_modules(package)
    out = subprocess.run(["node", str(JS / script), str(modules), *map(str, args)], capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout)
