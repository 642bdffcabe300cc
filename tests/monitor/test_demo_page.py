"""The guard's view of ``dps demo``: an agent killed while it starts is named as failed on the monitor page."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time

from tests.conftest import ROOT, child_env, free_port
from tests.monitor.conftest import wait_until
from tests.spine.test_demo import _agent_pid, dps_command


def test_agent_killed_at_start_is_shown_failed_by_name_on_the_page(tmp_path, browser):
    workdir = tmp_path / "demo"
    port = free_port()
    proc = subprocess.Popen([*dps_command(), "demo", "--duration", "60", "--port", str(port),
                             "--workdir", str(workdir)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=child_env(), cwd=ROOT)
    # bypass_csp: eval in the waits; ignore_https_errors: the demo's monitor may serve a self-signed certificate
    ctx = browser.new_context(viewport={"width": 1400, "height": 860}, bypass_csp=True, ignore_https_errors=True)
    try:
        pid = wait_until(lambda: _agent_pid(workdir / "sim.log", "array1"), 120, "the acoustic agent's pid")
        os.kill(pid, signal.SIGKILL)
        page = ctx.new_page()
        urls = [f"https://127.0.0.1:{port}/", f"http://127.0.0.1:{port}/"]  # HTTPS (tls: self_signed) or not
        wait_until(lambda: any(_reachable(page, u) for u in urls), 60, "the monitor page")
        page.wait_for_function("window.dps && window.dps.connected", timeout=30_000)
        # the banner names the agent and says how it failed; its row in the agents table says failed
        page.wait_for_function(
            "() => /array1 failed( at start)?: killed by signal 9/.test(document.getElementById('health').innerText)",
            timeout=60_000)
        row = page.locator("#agents tr", has_text="array1").first
        assert re.search(r"failed", row.inner_text()), row.inner_text()
        page.screenshot(path=str(tmp_path / "killed-agent.png"))
    finally:
        ctx.close()
        proc.send_signal(signal.SIGTERM)
        try:
            proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()


def _reachable(page, url: str) -> bool:
    try:
        page.goto(url, timeout=5_000)
        return True
    except Exception:
        time.sleep(0.2)
        return False
