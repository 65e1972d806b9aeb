"""`liftshield demo` end to end, as `make demo` runs it, with torch and pytest made unimportable
(the runtime install has neither)."""

import os
import re
import subprocess
import sys

from liftshield.sim.config import PATTERNS


def test_demo_runs_over_zenoh_without_torch_and_prints_the_comparison(tmp_path):
    for name in ("torch", "pytest", "hypothesis"):
        (tmp_path / f"{name}.py").write_text(f"raise ImportError('{name} is not in the runtime install')\n")
    env = {**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    proc = subprocess.run([sys.executable, "-m", "liftshield.cli", "demo", "--episodes", "1"],
                          capture_output=True, text=True, timeout=240, env=env,
                          start_new_session=True)
    out = proc.stdout
    assert proc.returncode == 0, (out[-3000:], proc.stderr[-3000:])
    assert "is not in the runtime install" not in proc.stderr
    for pattern in PATTERNS:
        table = out[out.index(f"{pattern} (1 episodes"):].split("\n\n")[0]
        rows = [line.split()[0] for line in table.splitlines()[2:]]
        assert rows[0].startswith("zenoh:") and "etd" in rows and "nearest" in rows, table
    assert re.search(r"step\s+300/300", out)  # live progress came through
    applied = re.search(r"over zenoh: (\d+)/(\d+) commands applied", out)
    assert applied and applied.group(1) == applied.group(2) == str(300 * len(PATTERNS))
    assert "accounted for (spawned = waiting + riding + delivered): True" in out
    # The same composition in-process (controller shield, then the gateway's) gives the same run.
    assert "zenoh run == in-process run (controller shield, then the gateway's): True" in out
