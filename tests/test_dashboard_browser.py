"""The dashboard in a real browser: headless Chromium (Debian's /usr/bin/chromium, installed by
`make test`) driven by Playwright, against real processes on loopback.

The site: building A (12 floors, 4 cars) commanded by a controller running an adversary under
the shield, so interventions happen; building B with no controller at all, so it serves itself.
A test zenoh session follows A's metrics to check the page shows what the building published.
The screenshots in docs/img/ are the ones these tests take with `make screenshots`
(LIFTSHIELD_SCREENSHOTS=docs/img); a plain run writes them to a temporary folder, so the suite
leaves the checkout as it found it.
"""

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import pytest
import zenoh

from liftshield.controller import protocol as P
from liftshield.controller.policy_source import PolicySource
from liftshield.controller.session import free_port, zenoh_config
from liftshield.sim.config import BuildingConfig
from liftshield.sim.evaluate import run_episode

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
IMG = Path(os.environ.get("LIFTSHIELD_SCREENSHOTS") or Path(tempfile.gettempdir()) / "liftshield-screenshots")
FLOORS, CARS = 12, 4


def _cli(log: Path, *args):
    """A liftshield process whose output goes to `log` (a file: a pipe nobody reads could fill
    and stall a chatty process)."""
    with open(log, "w") as out:
        p = subprocess.Popen([sys.executable, "-m", "liftshield.cli", *args], stdout=out,
                             stderr=subprocess.STDOUT, start_new_session=True)
    p.log = log
    return p


def _tail(proc) -> str:
    return proc.log.read_text()[-2000:]


def _wait_port(port: int, proc, timeout: float = 30.0) -> None:
    until = time.monotonic() + timeout
    while True:
        assert proc.poll() is None, _tail(proc)
        try:
            socket.create_connection(("127.0.0.1", port), 0.2).close()
            return
        except OSError:
            assert time.monotonic() < until, f"nothing listens on {port}"
            time.sleep(0.05)


def _wait_http(url: str, proc, timeout: float = 30.0) -> None:
    until = time.monotonic() + timeout
    while True:
        assert proc.poll() is None, _tail(proc)
        try:
            urllib.request.urlopen(url, timeout=1).read()
            return
        except OSError:
            assert time.monotonic() < until, f"{url} never answered"
            time.sleep(0.1)


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    if not os.path.exists(CHROMIUM):
        pytest.fail(f"no {CHROMIUM}: `make test` installs it (apt-get install chromium, as root)")
    tmp = tmp_path_factory.mktemp("dash")
    (tmp / "a.toml").write_text(f"n_floors = {FLOORS}\nn_elevators = {CARS}\n")
    pa, web = free_port(), free_port()
    ea = f"tcp/127.0.0.1:{pa}"
    # A listens; its controller, building B and the dashboard connect to it (A's peer routes for
    # its client, the dashboard, as for `liftshield status`).
    procs, spy, sub = [], None, None
    published: dict = {}  # the building's own word on its metrics, heard beside the dashboard

    def on_metrics(sample):
        msg = P.decode_metrics(sample.payload.to_bytes(), "A")
        if not msg.final:
            published[(msg.episode, msg.step)] = msg.figures

    try:
        procs.append(_cli(tmp / "a.log", "building", "--building-id", "A", "--listen", ea, "--config",
                          str(tmp / "a.toml"), "--speed", "10", "--steps", "3000", "--quiet",
                          "--wait-controller", "20"))
        procs.append(_cli(tmp / "ctl.log", "controller", "--policy", "adversarial:always_top", "--buildings", "A",
                          "--config", str(tmp / "a.toml"), "--connect", ea, "--log-level", "warning"))
        procs.append(_cli(tmp / "b.log", "building", "--building-id", "B", "--connect", ea, "--speed", "10",
                          "--steps", "3000", "--quiet", "--wait-controller", "0",
                          "--traffic", "lunch_time"))
        procs.append(_cli(tmp / "dash.log", "dashboard", "--connect", ea, "--port", str(web)))
        _wait_port(pa, procs[0])
        spy = zenoh.open(zenoh_config(connect=[ea], mode="client"))
        sub = spy.declare_subscriber(P.key("A", P.METRICS), on_metrics)
        url = f"http://127.0.0.1:{web}"
        _wait_http(url + "/healthz", procs[3])
        yield {"url": url, "published": published, "procs": procs}
    finally:  # every process group we started, also on failure
        if sub is not None:
            sub.undeclare()
        if spy is not None:
            spy.close()
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(10)


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory(prefix="liftshield-chromium-") as profile, \
            sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(
            profile, executable_path=CHROMIUM, headless=True, args=ARGS,
            viewport={"width": 1400, "height": 1000})
        try:
            yield ctx
        finally:
            ctx.close()


@pytest.fixture
def page(browser):
    """A tab whose console errors and page errors are collected; none may occur."""
    p = browser.new_page()
    p.errors = []
    p.on("console", lambda m: p.errors.append(m.text) if m.type == "error" else None)
    p.on("pageerror", lambda e: p.errors.append(str(e)))
    yield p
    errors = p.errors
    p.close()
    assert errors == [], errors


def _until(check, timeout=20.0, what="the page"):
    until = time.monotonic() + timeout
    while True:
        got = check()
        if got:
            return got
        assert time.monotonic() < until, f"timed out waiting for {what}"
        time.sleep(0.2)


def test_the_site_view_shows_every_building_with_its_mode(site, page):
    page.goto(site["url"] + "/")
    row = lambda b: page.locator(f'tr.building-row[data-building="{b}"]')  # noqa: E731
    _until(lambda: row("A").count() and row("B").count(), what="both buildings")
    # A is commanded (its shield may hold it in fallback: the adversary trips the red flags);
    # B has no controller at all, so it serves itself.
    _until(lambda: row("B").locator("td.mode").get_attribute("data-value") == "local control",
           what="B in local control")
    _until(lambda: row("A").locator("td.mode").get_attribute("data-value") in ("policy", "fallback")
           and "adversarial" in row("A").locator("td.model").inner_text()
           and row("A").locator("td.health").get_attribute("data-value") == "ok",
           what="A commanded, its controller healthy")
    _until(lambda: float(row("A").locator("td.interventions").get_attribute("data-value")) > 0,
           what="A's interventions counted")
    assert row("B").locator("td.health").get_attribute("data-value") == "no controller"
    IMG.mkdir(parents=True, exist_ok=True)
    page.set_viewport_size({"width": 1400, "height": 300})
    page.screenshot(path=str(IMG / "dashboard-site.png"), full_page=True)


def test_the_building_view_moves_matches_the_published_metrics_and_shows_interventions(site, page):
    page.goto(site["url"] + "/building/A")
    _until(lambda: page.locator("#shaft g.car").count(), what="the shaft")
    assert page.locator("#shaft g.floor").count() == FLOORS
    assert page.locator("#shaft g.car").count() == CARS
    assert page.locator("#mode-banner").get_attribute("data-mode") in ("policy", "fallback")
    figures = page.locator("#figures")

    def shown():
        # One read of the whole block (one script, between two renders): attribute by attribute,
        # a render in between paired one step's key with the next step's figures.
        got = figures.evaluate("""dl => ({step: dl.dataset.metricsStep, ep: dl.dataset.metricsEpisode,
            vals: Object.fromEntries([...dl.querySelectorAll('dd[data-key]')].map(
                d => [d.dataset.key, d.getAttribute('data-value')]))})""")
        vals = {k: got["vals"].get(k) for k in ("avg_wait_s", "p95_wait_s", "max_wait_s", "violations", "spawned")}
        return (int(got["ep"] or -1), int(got["step"] or -1)), vals

    first = _until(lambda: shown()[0][1] > 0 and shown(), what="published figures")
    later = _until(lambda: shown()[0] != first[0] and shown(), timeout=15, what="figures to update")
    for key, vals in (first, later):
        want = site["published"].get(key)
        assert want is not None, (key, sorted(site["published"])[-3:])
        for k, v in vals.items():
            assert float(v) == want[k], (key, k, v, want[k])
    positions = page.locator("#shaft g.car").evaluate_all("cs => cs.map(c => c.dataset.position)")
    _until(lambda: page.locator("#shaft g.car").evaluate_all(
        "cs => cs.map(c => c.dataset.position)") != positions, what="a car to move")
    # The adversary under the shield: repairs appear, each on the car it changed, with its rule.
    _until(lambda: page.locator("#interventions li").count() > 0, what="an intervention")
    item = page.locator("#interventions li").first
    assert item.get_attribute("data-rule") and int(item.get_attribute("data-car")) in range(CARS)
    _until(lambda: page.locator('#shaft g.intervention-badge[visibility="visible"]').count() > 0,
           what="a badge on a car")
    assert int(page.locator("#p95-plot").get_attribute("data-points")) >= 2
    page.screenshot(path=str(IMG / "dashboard-building.png"), full_page=True)


def test_a_try_it_race_runs_to_the_end_and_ends_as_eval_does(site, page):
    page.goto(site["url"] + "/try")
    page.fill("#steps", "5")  # below the bound: a clear message, nothing started
    page.click("#race")
    _until(lambda: "steps" in page.locator("#trial-error").inner_text(), what="the form's error")
    # The browser logs the refused request itself (a 4xx); that, and nothing else, is expected.
    assert [e for e in page.errors if "status of 422" not in e] == [] and page.errors, page.errors
    page.errors.clear()
    page.select_option("#policy-a", "nearest")
    page.select_option("#policy-b", "random")
    page.uncheck("#shield-b")  # "switch to Random — notice the chaos"
    page.select_option("#traffic", "morning_rush")
    page.fill("#seed", "7")
    page.fill("#steps", "150")
    page.select_option("#speed", "100")
    page.click("#race")
    _until(lambda: page.locator("#trial-status").get_attribute("data-done") == "true",
           timeout=30, what="the race to end")
    assert page.locator("#trial-error").inner_text() == ""
    config = BuildingConfig()
    for lane, (policy, shield) in enumerate([("nearest", True), ("random", False)]):
        final = page.locator(f'#lanes .lane[data-lane="{lane}"] dl.final')
        shown = {k: float(final.locator(f'dd[data-key="{k}"]').get_attribute("data-value"))
                 for k in ("avg_wait_s", "max_wait_s", "served", "spawned")}
        want, _ = run_episode(config, "morning_rush", 7, PolicySource(policy, shield=shield)
                              .make(config)[1], steps=150)
        assert shown == {k: getattr(want, k) for k in shown}, (policy, shown)
    page.screenshot(path=str(IMG / "dashboard-try.png"), full_page=True)


def test_optional_car_fields_are_shown_as_they_come(site, page):
    """A per-car mode (car faults add one to the state) shows on its car, whatever its name;
    'normal' and an absent field show nothing."""
    from liftshield.sim.building import Building

    state = P.state_to_payload(Building(BuildingConfig()).reset(0))
    state["cars"][1]["mode"] = "out_of_service"
    state["cars"][2]["mode"] = "normal"
    page.goto(site["url"] + "/try")
    shown = page.evaluate("""async (state) => {
        const m = await import("/static/shaft.js");
        const svg = document.createElementNS("http://www.w3.org/2000/svg", "svg");
        document.body.appendChild(svg);
        m.drawShaft(svg, state, []);
        return [...svg.querySelectorAll("g.car .car-mode")].map(e => e.textContent);
    }""", state)
    assert shown == ["", "out_of_service", ""]
