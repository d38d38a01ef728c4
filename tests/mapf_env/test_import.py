"""The dependency direction: mapf_env must stay free of torch."""

from __future__ import annotations

import subprocess
import sys


def test_import_does_not_load_torch() -> None:
    code = ("import sys, mapf_env; env = mapf_env.parallel_env(n_agents=2); env.reset(seed=0);"
            " env.state(); print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"
