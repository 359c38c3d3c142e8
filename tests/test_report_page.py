"""report.html of a run folder and of a suite's report folder: what the page shows, that every string from a
file is escaped, that every link is relative and names a file of the folder, that nothing is fetched from
elsewhere; and the page in a real headless Chromium (Debian's `chromium`): no console errors, every image
loads, the video plays, nothing wider than a phone's screen, screenshots at a desktop's and a phone's width.

Set RLCR_REPORT_SHOTS=DIR to keep the screenshots (they go to the test's temporary folder otherwise).
"""

from __future__ import annotations

import functools
import html.parser
import http.server
import json
import os
import shutil
import threading
from dataclasses import replace
from pathlib import Path
from urllib.parse import unquote, urlsplit

import pytest
from headless_chromium import HeadlessChromium, chromium_binary

from rlcr.audit import Audit
from rlcr.cli import main
from rlcr.control.closed_loop import ClosedLoopConfig
from rlcr.control.mpc_problem import MpcConfig
from rlcr.evaluation.report import write_report
from rlcr.evaluation.report_page import write_suite_page
from rlcr.evaluation.runner import run_suite
from rlcr.evaluation.suite import suite_from_toml
from rlcr.planning.reference import ReferenceConfig
from rlcr.run import RunConfig, run, write_run
from rlcr.run.figures import FIGURE_FILES
from rlcr.run.report_page import REPORT_PAGE, esc, href, write_run_page

pytestmark = pytest.mark.slow  # every test looks at a real run or suite: closed loops of seconds

QUICK = RunConfig(scenario="paper-2v", strategy="search", plant="kinematic", video=False, figures=True,
                  mpc=MpcConfig(horizon=12), reference=ReferenceConfig(elements_per_step=1, degree=3),
                  closed_loop=ClosedLoopConfig(max_time=5.0))  # short: a timeout, with every file written
SUITE = """
name = "page"
description = "two controllers on paper-2v, runs kept"
keep_runs = true
[scenarios]
names = ["paper-2v"]
[run]
plant = "kinematic"
strategy = "search"
figures = true
controllers = ["dmpc", "tracking"]
[mpc]
horizon = 8
[closed_loop]
max_time = 2.0
"""
HOSTILE = '<script>alert("x")</script> & <img src=x onerror=alert(1)>'


class PageParts(html.parser.HTMLParser):
    """What a page refers to (every href and src), its tags, and its text."""

    def __init__(self):
        super().__init__()
        self.links: list[str] = []
        self.tags: list[tuple[str, dict]] = []
        self.text: list[str] = []

    def handle_starttag(self, tag, attrs):
        attributes = dict(attrs)
        self.tags.append((tag, attributes))
        self.links += [attributes[a] for a in ("href", "src") if attributes.get(a) is not None]

    def handle_data(self, data):
        self.text.append(data)


def parts_of(path: Path) -> PageParts:
    parser = PageParts()
    parser.feed(path.read_text(encoding="utf-8"))
    return parser


def assert_self_contained(page: Path) -> PageParts:
    """No script, nothing from elsewhere, and every link a relative one to an existing file of the page's
    folder."""
    parts = parts_of(page)
    text = page.read_text(encoding="utf-8")
    assert "http://" not in text and "https://" not in text and "//" not in " ".join(parts.links)
    assert not [t for t, _ in parts.tags if t in ("script", "iframe", "object", "embed")]
    assert '<meta name="viewport" content="width=device-width, initial-scale=1">' in text
    folder = page.parent.resolve()
    for target in parts.links:
        if target.startswith("#") or target == "data:,":  # anchors in the page; the empty favicon
            continue
        split = urlsplit(target)
        assert not split.scheme and not split.netloc and not target.startswith("/"), target
        path = (folder / unquote(split.path)).resolve()
        assert path.is_relative_to(folder) and path.exists(), target
    return parts


@pytest.fixture(scope="module")
def kinematic_run(tmp_path_factory):
    return write_run(run(QUICK), tmp_path_factory.mktemp("kinematic") / "paper-2v")


@pytest.fixture(scope="module")
def mujoco_run(tmp_path_factory):
    """A short MuJoCo run with its video (4 s: a timeout, with everything written)."""
    config = replace(QUICK, plant="mujoco", video=True, closed_loop=ClosedLoopConfig(max_time=4.0))
    return write_run(run(config), tmp_path_factory.mktemp("mujoco") / "paper-2v-mujoco")


@pytest.fixture(scope="module")
def suite_folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("suite")
    suite = suite_from_toml(SUITE, "page.toml", base=None)
    write_report(suite, run_suite(suite, out, workers=1, progress=False), out)
    return out


def test_a_run_writes_its_page_with_summary_figures_and_every_audited_pair(kinematic_run):
    page = kinematic_run / REPORT_PAGE
    parts = assert_self_contained(page)
    text = page.read_text(encoding="utf-8")
    metrics = json.loads((kinematic_run / "metrics.json").read_text())
    audit = Audit.read(kinematic_run / "audit.json")
    assert f"{metrics['min_distance_vehicle_vehicle_m']:.4f} m" in text
    assert f"{metrics['min_distance_vehicle_obstacle_m']:.4f} m" in text
    for label in ("intervals below d_min", "contacts (MuJoCo)", "braking fallbacks", "real-time factor",
                  "controller"):
        assert f">{label}</th>" in text
    images = [a["src"] for t, a in parts.tags if t == "img"]
    assert images == [href(f"figures/{f}") for f in FIGURE_FILES.values()]
    assert "<video" not in text and "made no video" in text  # video = false: said, not a broken player
    audit_rows = text.split('id="audit"')[1].split("</section>")[0].count("<tr")
    assert audit_rows == len(audit.pairs) + 1  # one per pair, and the header
    for pair in audit.pairs:
        assert f"<td>{esc(pair.second)}</td>" in text and f"{pair.min_distance:.4f}" in text


def test_a_run_page_shows_its_video_and_says_so_when_there_is_none(mujoco_run, tmp_path):
    text = (mujoco_run / REPORT_PAGE).read_text(encoding="utf-8")
    assert_self_contained(mujoco_run / REPORT_PAGE)
    assert '<video controls preload="auto" playsinline src="video.mp4">' in text
    copy = shutil.copytree(mujoco_run, tmp_path / "copy")
    (copy / "video.mp4").unlink()
    write_run_page(copy)
    text = (copy / REPORT_PAGE).read_text(encoding="utf-8")
    assert "<video" not in text and "no video.mp4" in text


def test_strings_from_the_files_are_escaped(kinematic_run, tmp_path):
    copy = shutil.copytree(kinematic_run, tmp_path / "hostile")
    metrics = json.loads((copy / "metrics.json").read_text())
    metrics |= {"scenario": HOSTILE, "controller": HOSTILE, "first_controller_fault": HOSTILE}
    metrics["vehicles"] = {HOSTILE: next(iter(metrics["vehicles"].values()))}
    (copy / "metrics.json").write_text(json.dumps(metrics))
    audit = json.loads((copy / "audit.json").read_text())
    audit["pairs"][0]["second"] = HOSTILE
    (copy / "audit.json").write_text(json.dumps(audit))
    write_run_page(copy)
    page = copy / REPORT_PAGE
    parts = assert_self_contained(page)
    text = page.read_text(encoding="utf-8")
    assert "<script" not in text and "onerror" not in [k for _, a in parts.tags for k in a]
    assert esc(HOSTILE) in text
    assert sum(HOSTILE in t for t in parts.text) >= 5  # the text the reader sees is the file's


def test_a_suite_writes_its_page_with_the_comparison_every_plot_and_a_row_per_run(suite_folder):
    page = suite_folder / REPORT_PAGE
    parts = assert_self_contained(page)
    text = page.read_text(encoding="utf-8")
    summary = json.loads((suite_folder / "summary.json").read_text())
    assert set(summary["controllers"]) == {"dmpc", "tracking"}
    comparison = text.split('id="controllers"')[1].split("</section>")[0]
    assert "<code>dmpc</code>" in comparison and "<code>tracking</code>" in comparison
    images = {a["src"] for t, a in parts.tags if t == "img"}
    assert images == {href(f"plots/{p.name}") for p in (suite_folder / "plots").glob("*.png")}
    assert "plots/controllers.png" in images
    for key in ("paper-2v@dmpc", "paper-2v@tracking"):
        assert f"<code>{key}</code>" in text
        for target in (f"runs/{key}/report.html", f"runs/{key}/figures/fig7_snapshots.png",
                       f"results/{key}.json"):
            assert href(target) in parts.links, target
        assert_self_contained(suite_folder / "runs" / key / REPORT_PAGE)
    assert "two controllers on paper-2v, runs kept" in text and "plant kinematic" in text
    slow = summary["slow_solves"]
    assert "MPC solves over 0.5 s / over 1 s (periods)" in text
    assert f"{slow['over_0_5_s']} / {slow['over_1_s']}" in text
    worker = summary["worker_time_s"]
    stages = " / ".join(f"{worker[k]:.0f}" for k in ("strategy", "references", "closed_loop", "audit"))
    assert "worker time: strategies / references / closed loops / audits (sum)" in text
    assert f"{stages} s" in text


def test_rlcr_report_writes_the_page_again_and_refuses_other_folders(suite_folder, kinematic_run, tmp_path,
                                                                     capsys):
    for folder in (suite_folder, kinematic_run):
        before = (folder / REPORT_PAGE).read_text(encoding="utf-8")
        (folder / REPORT_PAGE).unlink()
        assert main(["report", str(folder)]) == 0
        assert f"wrote {folder / REPORT_PAGE}" in capsys.readouterr().out
        again = (folder / REPORT_PAGE).read_text(encoding="utf-8")
        if folder == kinematic_run:
            assert again == before
        else:  # from the folder alone: the same page but for the settings line, which only the suite knows
            assert "<p>plant kinematic" in before and "<p>plant " not in again
            assert again.split('<section id="summary">')[1] == before.split('<section id="summary">')[1]
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    assert main(["report", str(tmp_path / "other")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rlcr: error:") and "not a run folder or a suite's report folder" in err
    assert not (tmp_path / "other" / REPORT_PAGE).exists()


def test_a_suite_that_keeps_no_runs_links_its_results_only(suite_folder, tmp_path):
    copy = shutil.copytree(suite_folder, tmp_path / "no-runs", ignore=shutil.ignore_patterns("runs"))
    suite = suite_from_toml(SUITE.replace("keep_runs = true", "keep_runs = false"), "page.toml", base=None)
    for known in (suite, None):  # as rlcr eval writes it, and from the folder alone
        write_suite_page(copy, known)
        parts = assert_self_contained(copy / REPORT_PAGE)
        text = (copy / REPORT_PAGE).read_text(encoding="utf-8")
        assert "does not keep its runs" in text
        assert not [link for link in parts.links if link.startswith("runs/")]
        assert href("results/paper-2v@dmpc.json") in parts.links


# ---------------------------------------------------------------- in a real browser


@pytest.fixture(scope="module")
def browser():
    if chromium_binary() is None:
        pytest.skip("the browser tests of report.html need Debian's chromium: install chromium "
                    "(apt-get install chromium; `make test` does it as root)")
    pytest.importorskip("websocket", reason="the browser tests need websocket-client: pip install "
                                            "'rlcr[test]'")
    with HeadlessChromium() as chromium:
        yield chromium


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


@pytest.fixture(scope="module")
def served(mujoco_run, suite_folder, tmp_path_factory):
    """A static server on 127.0.0.1 for a folder that holds the MuJoCo run and the suite (copied: a page
    must work wherever its folder goes)."""
    root = tmp_path_factory.mktemp("served")
    shutil.copytree(mujoco_run, root / "run")
    shutil.copytree(suite_folder, root / "suite")
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0),
                                             functools.partial(_QuietHandler, directory=str(root)))
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield root, f"http://127.0.0.1:{server.server_address[1]}"
    server.shutdown()
    server.server_close()


def shots_folder(tmp_path: Path) -> Path:
    folder = Path(os.environ.get("RLCR_REPORT_SHOTS") or tmp_path)
    folder.mkdir(parents=True, exist_ok=True)
    return folder


IMAGES_LOADED = """Promise.all(Array.from(document.images, img => img.decode().then(
    () => [img.getAttribute('src'), img.naturalWidth], () => [img.getAttribute('src'), 0])))"""
VIDEO_PLAYS = """(async () => {
  const v = document.querySelector('video');
  const types = {mp4: v.canPlayType('video/mp4'), h264: v.canPlayType('video/mp4; codecs="avc1.640028"')};
  if (v.readyState < 1) await new Promise((ok, no) => {
    v.addEventListener('loadedmetadata', ok, {once: true});
    const failed = () => no(new Error('video error ' + (v.error && v.error.code)));
    v.addEventListener('error', failed, {once: true});
  });
  v.muted = true;
  await v.play();
  await new Promise(ok => { const wait = () => v.currentTime > 0.2 ? ok() : setTimeout(wait, 50); wait(); });
  v.pause();
  return {types, readyState: v.readyState, width: v.videoWidth, height: v.videoHeight, duration: v.duration,
          played: v.currentTime, error: v.error && v.error.code};
})()"""
OVERFLOW = "[document.documentElement.scrollWidth, window.innerWidth]"
VIDEOS_SHOW_A_FRAME = """Promise.all(Array.from(document.querySelectorAll('video'), v => new Promise(ok => {
    if (v.readyState >= 2) ok(v.readyState);
    else {
      v.addEventListener('loadeddata', () => ok(v.readyState));
      setTimeout(() => ok(v.readyState), 10000);
    }
  }))).then(states => new Promise(
    ok => requestAnimationFrame(() => requestAnimationFrame(() => ok(states)))))"""


def look_at(browser, url: str, origin: str, shot: Path, width: int, height: int, mobile: bool):
    """Open `url` at a size, check what every page must pass, take the screenshot; returns the tab."""
    tab = browser.open(url, width=width, height=height, mobile=mobile)
    images = tab.evaluate(IMAGES_LOADED)
    assert images and all(w > 0 for _, w in images), images
    scroll_width, viewport = tab.evaluate(OVERFLOW)
    assert scroll_width <= viewport, (scroll_width, viewport)  # only tables scroll sideways, in their boxes
    # every request goes to the folder's server (the player's own icons are data: URLs)
    assert all(u.startswith((origin + "/", "data:")) for u in tab.requested_urls())
    # the video preloads: before anyone presses play it shows its first frame, not a black box
    assert all(state >= 2 for state in tab.evaluate(VIDEOS_SHOW_A_FRAME))
    tab.evaluate("window.scrollTo(0, 0)")
    assert tab.screenshot(shot).stat().st_size > 10_000
    return tab


@pytest.mark.parametrize(("name", "width", "height", "mobile"),
                         [("desktop", 1280, 900, False), ("phone", 390, 844, True)])
def test_the_run_page_in_chromium_loads_cleanly_and_its_video_plays(browser, served, tmp_path, name, width,
                                                                     height, mobile):
    _root, origin = served
    tab = look_at(browser, f"{origin}/run/report.html", origin, shots_folder(tmp_path) / f"run-{name}.png",
                  width, height, mobile)
    video = tab.evaluate(VIDEO_PLAYS)
    # Debian's chromium plays the H.264 (yuv420p) mp4s imageio-ffmpeg writes
    assert video["types"]["h264"] == "probably" and video["error"] is None, video
    assert video["readyState"] >= 2 and video["played"] > 0.2
    assert (video["width"], video["height"]) == (640, 480)
    assert tab.problems() == []


@pytest.mark.parametrize(("name", "width", "height", "mobile"),
                         [("desktop", 1280, 900, False), ("phone", 390, 844, True)])
def test_the_suite_page_in_chromium_loads_cleanly(browser, served, tmp_path, name, width, height, mobile):
    _root, origin = served
    shot = shots_folder(tmp_path) / f"suite-{name}.png"
    tab = look_at(browser, f"{origin}/suite/report.html", origin, shot, width, height, mobile)
    assert tab.problems() == []
    # the links of the scenario rows lead to pages that load too
    pages = tab.evaluate("Array.from(document.querySelectorAll('a[href$=\"report.html\"]'), a => a.href)")
    assert len(pages) == 2
    run_tab = browser.open(pages[0], width=width, height=height, mobile=mobile)
    assert run_tab.evaluate("document.title").startswith("rlcr run") and run_tab.problems() == []


def test_the_run_page_works_from_the_file_system(browser, mujoco_run):
    tab = browser.open((mujoco_run / REPORT_PAGE).as_uri(), width=1280, height=900)
    assert all(w > 0 for _, w in tab.evaluate(IMAGES_LOADED))
    metadata = """new Promise(ok => { const v = document.querySelector('video');
        if (v.readyState >= 1) ok(v.readyState); else v.onloadedmetadata = () => ok(v.readyState); })"""
    assert tab.evaluate(metadata) >= 1
    assert tab.problems() == []


def test_the_browser_checks_see_a_broken_image_a_console_error_and_a_page_too_wide(browser, tmp_path):
    """The checks above can fail: a page with each fault shows it."""
    page = tmp_path / "broken.html"
    page.write_text('<!DOCTYPE html><html><head><meta name="viewport" content="width=device-width">'
                    '<link rel="icon" href="data:,"></head><body><img src="missing.png">'
                    '<div style="width: 2000px">wide</div><script>console.error("broken")</script>'
                    "</body></html>")
    tab = browser.open(page.as_uri(), width=390, height=844, mobile=True)
    assert tab.evaluate(IMAGES_LOADED) == [["missing.png", 0]]
    scroll_width, viewport = tab.evaluate(OVERFLOW)
    assert scroll_width > viewport
    problems = tab.problems()
    assert any("console.error: broken" in p for p in problems), problems
    assert any("ERR_FILE_NOT_FOUND" in p for p in problems), problems
