"""``bendlab sim`` in its own process and a rig config that talks to it as to a real rig (no ``[sim]``).

Shared by the tests that need the runner and the devices in different processes: the scripted real-rig
campaign (tests/integrity/test_campaign_input.py) and the bench page (tests/app/test_bench.py).
"""

from __future__ import annotations

import json
import subprocess
import sys
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
PHOTO = ROOT / "tests" / "data" / "stiff_tube_on_platform.png"  # its tube: D 13.2 mm, t 3.1 mm, 0.1022 mm/px


@contextmanager
def sim_process_rig(folder: Path):
    """Yield the path of a rig config (written into ``folder``) without ``[sim]`` pointing at a ``bendlab sim``
    process: real Modbus servers in real time (a real rig's session runs on the wall clock), a material that
    does not creep (relaxed = instant modulus), and a file camera returning a photo of a 13.2 x 3.1 mm tube,
    so the tests of those tubes end ok.  The process is stopped on leaving."""
    from rig.sim.servers import free_tcp_port

    port = free_tcp_port()
    proc = subprocess.Popen(
        [sys.executable, "-c", "from bendlab.cli import main; main()", "sim", "--rig", str(CONFIGS / "rig-sim.toml"),
         "--json", "--duration", "600", "--set", f"vise.link.port={port}", "--set", f"force.link.port={port}",
         "--set", "sim.time_scale=1.0", "--set", "sim.material.relaxed_modulus_mpa=15.0"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = [json.loads(proc.stdout.readline()) for _ in range(2)]
        assert {d["device"] for d in lines} == {"vise", "force"}, lines
        text = (CONFIGS / "rig-sim.toml").read_text()
        text = text[: text.index("\n[sim]\n")]  # no [sim]: a real rig, as far as bendlab knows
        text = text.replace("port = 0 ", f"port = {port} ").replace("port = 0\n", f"port = {port}\n")
        text = text.replace('profile = "profiles/', f'profile = "{CONFIGS}/profiles/')
        text += f'\n[camera]\nkind = "file"\npath = "{PHOTO}"\nmm_per_px = 0.1022\n'
        assert text.count(f"port = {port}") == 2
        path = Path(folder) / "rig-real.toml"
        path.write_text(text)
        yield path
    finally:
        proc.terminate()
        proc.wait(timeout=10)
