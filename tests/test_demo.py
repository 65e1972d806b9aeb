"""`liftshield demo` end to end, as `make demo` runs it, with torch and pytest made unimportable
(the runtime install has neither)."""

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
import urllib.request

from liftshield.sim.config import PATTERNS


def _watch(url: str, seen: dict) -> None:
    """Poll the dashboard's site view until the demo's building shows, commanded."""
    until = time.monotonic() + 120
    while time.monotonic() < until:
        try:
            site = json.loads(urllib.request.urlopen(url + "api/site", timeout=2).read())
            for b in site["buildings"]:
                if b["step"] and b["mode"] in ("policy", "fallback"):
                    seen[b["building_id"]] = b
                    return
        except OSError:
            pass
        time.sleep(0.3)


def test_demo_runs_over_zenoh_without_torch_and_prints_the_comparison(tmp_path):
    for name in ("torch", "pytest", "hypothesis"):
        (tmp_path / f"{name}.py").write_text(f"raise ImportError('{name} is not in the runtime install')\n")
    env = {**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    proc = subprocess.Popen([sys.executable, "-m", "liftshield.cli", "demo", "--episodes", "1"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                            start_new_session=True)
    lines, seen = [], {}
    try:
        for line in proc.stdout:  # while it runs: the dashboard's address, and the page serves it
            lines.append(line)
            m = re.match(r"dashboard: (http://127\.0\.0\.1:\d+/)", line)
            if m:
                threading.Thread(target=_watch, args=(m.group(1), seen), daemon=True).start()
        proc.wait(240)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
    out, stderr = "".join(lines), proc.stderr.read()
    assert proc.returncode == 0, (out[-3000:], stderr[-3000:])
    assert seen.get("demo"), seen  # the dashboard heard the demo's building while it ran
    assert "is not in the runtime install" not in stderr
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
