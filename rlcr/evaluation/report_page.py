"""`report.html` of a suite's report folder: the suite as one page to look at.

It shows the summary (summary.json), the comparison of the controllers when the suite compared several
(`--controllers`), every plot in `plots/`, and one row per scenario (metrics.csv) with its outcome and links
to its result file and, when the suite keeps its runs (`keep_runs = true`), to its run's page, video and
figures under `runs/KEY/`. Like a run's page (`rlcr.run.report_page`, whose helpers it uses): inline CSS, no
script, nothing fetched from elsewhere, relative links only, readable on a phone, every string from a file
escaped.

`write_suite_page(folder, suite)` reads what `rlcr.evaluation.report.write_report` wrote (it is called last
there); `rlcr report SUITE_DIR` writes it again for a folder, without the suite's settings line when only the
folder is known.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

from rlcr.core.userfiles import InputFileError, RunFileError, read_user_text, read_user_toml
from rlcr.evaluation.suite import Suite
from rlcr.run.figures import FIGURE_FILES, FIGURES_DIR
from rlcr.run.report_page import (
    REPORT_PAGE,
    VIDEO_FILE,
    Cell,
    badge,
    cell,
    esc,
    image_figure,
    key_value_table,
    link,
    number,
    page,
    read_json_object,
    short_cell,
    table,
    write_page,
)

PLOTS_DIR, RUNS_DIR, RESULTS_DIR = "plots", "runs", "results"
COMPARISON_PLOT = "controllers.png"  # rlcr.evaluation.report's plot of the controllers side by side
PLOT_CAPTIONS = {
    "margins.png": "Smallest distance per scenario (FCL), vehicle-vehicle and vehicle-obstacle, d_min dashed",
    "time_to_goal.png": "Time to goal of every vehicle that arrived",
    "solve_times.png": "MPC solve times of every solve, percentiles marked",
    COMPARISON_PLOT: "The controllers side by side: success, smallest distances, step times, time to goal",
}
"""Captions of the plots `rlcr.evaluation.report.write_plots` draws (others are shown under their names)."""
SUITE_FILES = ("summary.md", "summary.json", "metrics.csv", "suite.toml")
"""The report folder's files the page links to, when the folder has them."""
SHORT_FIGURE_NAMES = {"fig5": "5", "fig6": "6", "fig7": "7", "fig8": "8", "fig9a": "9a", "fig9b": "9b"}


def _pct(rate: object) -> str:
    return number(rate, 1, "%", 100.0)


def _triple(d: dict, keys: tuple[str, ...], digits: int, scale: float = 1.0) -> str:
    return " / ".join(number(d.get(k), digits, scale=scale) for k in keys)


def _counts(d: dict | None) -> str:
    return "; ".join(f"{k}: {v}" for k, v in sorted((d or {}).items())) or "-"


def suite_summary_rows(s: dict) -> list[tuple[str, str]]:
    """The suite's headline figures (summary.json) as (label, value) rows, as in summary.md."""
    st, ttg = s.get("solve_time_s") or {}, s.get("time_to_goal_s") or {}
    vv, vo = s.get("min_distance_vehicle_vehicle_m") or {}, s.get("min_distance_vehicle_obstacle_m") or {}
    messages = s.get("messages") or {}
    return [
        ("success rate",
         f"{_pct(s.get('success_rate'))} ({s.get('successes', '-')} of {s.get('scenarios', '-')})"),
        ("completed / failed / crashed", (f"{s.get('completed', '-')} / {s.get('failed', '-')} / "
                                         f"{s.get('crashed', '-')}")),
        ("end status", ", ".join(f"{k} {v}" for k, v in sorted((s.get("status") or {}).items())) or "-"),
        ("collisions (FCL pairs with negative distance)",
         f"{s.get('collisions', '-')} in {s.get('scenarios_with_collisions', '-')} scenarios"),
        ("intervals below d_min (FCL)",
         f"{s.get('intervals_below_d_min', '-')} in {s.get('scenarios_below_d_min', '-')} scenarios"),
        ("contacts (MuJoCo)", str(s.get("contacts", "-"))),
        ("min distance vehicle-vehicle: min / p5 / median", f"{_triple(vv, ('min', 'p5', 'median'), 3)} m"),
        ("min distance vehicle-obstacle: min / p5 / median", f"{_triple(vo, ('min', 'p5', 'median'), 3)} m"),
        ("time to goal: median / p95 / max",
         (f"{_triple(ttg, ('median', 'p95', 'max'), 1)} s ({ttg.get('reached', '-')} of "
         f"{ttg.get('vehicles', '-')} vehicles reached)")),
        ("MPC solve time: median / p95 / p99 / max",
         f"{_triple(st, ('median', 'p95', 'p99', 'max'), 1, 1e3)} ms over {st.get('count', '-')} solves"),
        ("MPC solves over 0.5 s / over 1 s (periods)",
         _triple(s.get("slow_solves") or {}, ("over_0_5_s", "over_1_s"), 0)),
        ("braking fallbacks", str(s.get("fallbacks", "-"))),
        ("controller faults / deadline misses (periods)",
         f"{s.get('controller_faults', '-')} / {s.get('deadline_misses', '-')}"),
        ("stale predictions used (solves)", str(s.get("stale_solves", "-"))),
        ("messages delivered / dropped / silenced",
         " / ".join(str(messages.get(k, "-")) for k in ("delivered", "dropped", "silenced"))),
        ("step duration (s per strategy step): scenarios", _counts(s.get("step_durations_s"))),
        ("strategy sources", _counts(s.get("strategy_sources"))),
        ("policy failures (search stood in)", str(s.get("policy_failures", "-"))),
        ("strategy failures", str(len(s.get("strategy_failures") or []))),
        ("worker wall time (sum)", number(s.get("wall_s"), 0, "s")),
        ("worker time: strategies / references / closed loops / audits (sum)", stage_times_text(s)),
        ("references' time by step duration: scenarios, all solves / kept references",
         reference_times_text(s)),
        ("code that ran the scenarios", _counts(s.get("code"))),
        ("machines that ran them", _counts(s.get("machines"))),
    ]


def stage_times_text(s: dict) -> str:
    """Summed worker time (s) of a summary's strategies / references / closed loops / audits ("-" in a
    summary from before it had them)."""
    w = s.get("worker_time_s")
    if not w:
        return "-"
    return " / ".join(f"{w[k]:.0f}" for k in ("strategy", "references", "closed_loop", "audit")) + " s"


def reference_times_text(s: dict) -> str:
    """Per step duration: scenarios, the references' summed time / that of the kept references' solves."""
    rows = (s.get("worker_time_s") or {}).get("references_by_step_duration", {}).items()
    return "; ".join(f"{d} s: {r['scenarios']}, {r['references_s']:.0f} / {r['kept_s']:.0f} s"
                     for d, r in rows) or "-"


def comparison_table(controllers: dict) -> str:
    """One row per controller (summary.json's `controllers`), the columns of summary.md's comparison."""
    headers = ("controller", "success", "collisions (FCL pairs)", "intervals below d_min", "contacts",
               "min veh-veh / veh-obs (m)", "time to goal median / max (s), reached",
               "solve time median / p95 / p99 / max (ms)", "deadline misses", "controller faults",
               "real-time factor min / median")
    rows, classes = [], []
    for name, c in controllers.items():
        c = c if isinstance(c, dict) else {}
        st, ttg = c.get("solve_time_s") or {}, c.get("time_to_goal_s") or {}
        rtf = c.get("real_time_factor") or {}
        rows.append([
            Cell(f"<code>{esc(name)}</code>"),
            cell(f"{c.get('successes', '-')} of {c.get('scenarios', '-')}"),
            cell(c.get("collisions", "-"), True), cell(c.get("intervals_below_d_min", "-"), True),
            cell(c.get("contacts", "-"), True),
            cell(f"{number(c.get('min_distance_vehicle_vehicle_m'))} / "
                 f"{number(c.get('min_distance_vehicle_obstacle_m'))}", True),
            cell(f"{_triple(ttg, ('median', 'max'), 1)}, {ttg.get('reached', '-')} of "
                 f"{ttg.get('vehicles', '-')}", True),
            cell(_triple(st, ("median", "p95", "p99", "max"), 1, 1e3), True),
            cell(c.get("deadline_misses", "-"), True), cell(c.get("controller_faults", "-"), True),
            cell(_triple(rtf, ("min", "median"), 2), True)])
        classes.append("alert" if c.get("collisions") else "")
    return table(headers, rows, classes) + (
        "<p>Collisions are FCL pairs whose signed distance went negative; the solve time is each "
        "controller step's own record (the centralized MPC's is the whole fleet's problem); a deadline miss "
        "is a step longer than the control period; the real-time factor is simulated time over the time the "
        "controllers took, the slowest per period.</p>")


def _plain_name(key: str) -> bool:
    """A key that names a file of a folder (no separator, not `.` or `..`): only such keys are linked."""
    return bool(key) and Path(key).name == key and key not in (".", "..") and "\\" not in key


def _links(folder: Path, key: str) -> str:
    """The links of one scenario's row to the files the folder holds: its result, its run's page, video and
    figures."""
    if not _plain_name(key):
        return "-"
    found = []
    result = f"{RESULTS_DIR}/{key}.json"
    if (folder / result).is_file():
        found.append(link(result, "result"))
    run = f"{RUNS_DIR}/{key}"
    if (folder / run / REPORT_PAGE).is_file():
        found.append(link(f"{run}/{REPORT_PAGE}", "run page"))
    if (folder / run / VIDEO_FILE).is_file():
        found.append(link(f"{run}/{VIDEO_FILE}", "video"))
    figures = [link(f"{run}/{FIGURES_DIR}/{file}", SHORT_FIGURE_NAMES.get(name, name))
               for name, file in FIGURE_FILES.items() if (folder / run / FIGURES_DIR / file).is_file()]
    if figures:
        found.append(f"fig. {' '.join(figures)}")
    return " · ".join(found) or "-"


def _outcome(row: dict) -> str:
    """A row's outcome in one cell: success or not, and the end status (or failed / crashed)."""
    if row.get("outcome") != "completed":
        return str(row.get("outcome") or "-")
    return f"{'success' if row.get('success') == 'True' else 'no'} ({row.get('status') or '-'})"


def scenario_table(folder: Path, rows: list[dict], compared: bool) -> str:
    """One row per scenario: its key with the links to its files under it, the outcome and the figures."""
    headers = ("scenario and files", *(("controller",) if compared else ()), "outcome",
               "min distance veh-veh / veh-obs (m)", "below d_min", "contacts", "fallbacks",
               "max time to goal (s)")
    body, classes = [], []
    for row in rows:
        key = row.get("key", "")
        body.append([
            Cell(f'<code>{esc(key)}</code><div class="files-of">{_links(folder, key)}</div>', "links"),
            *((cell(row.get("controller", "")),) if compared else ()), short_cell(_outcome(row)),
            cell(f"{row.get('min_distance_vehicle_vehicle_m') or '-'} / "
                 f"{row.get('min_distance_vehicle_obstacle_m') or '-'}", True),
            *(cell(row.get(k) or "-", True) for k in ("intervals_below_d_min", "contacts", "fallbacks",
                                                       "max_time_to_goal_s"))])
        classes.append("" if row.get("success") == "True" else "alert")
    return table(headers, body, classes) if body else '<p class="note">metrics.csv lists no scenarios.</p>'


def read_metrics_rows(folder: Path) -> list[dict]:
    """The rows of the folder's metrics.csv (one per scenario, as `rlcr.evaluation.report.scenario_row`)."""
    path = folder / "metrics.csv"
    if not path.is_file():
        raise RunFileError(f"{path}: no such file (a suite's page shows its metrics.csv)")
    try:
        return list(csv.DictReader(io.StringIO(read_user_text(path, "suite metrics"), newline="")))
    except csv.Error as exc:
        raise RunFileError(f"{path}: not a CSV file ({exc})") from None


def _plots(folder: Path) -> list[str]:
    """The plots in plots/, the report's own in their order first, then any other PNG by name."""
    plots = folder / PLOTS_DIR
    names = sorted(p.name for p in plots.glob("*.png")) if plots.is_dir() else []
    order = list(PLOT_CAPTIONS)
    return sorted(names, key=lambda n: (order.index(n) if n in order else len(order), n))


def _description(folder: Path) -> str:
    try:
        value = read_user_toml(folder / "suite.toml", "suite").get("description", "")
    except InputFileError:
        return ""
    return value if isinstance(value, str) else ""


def settings_line(suite: Suite, controllers: dict) -> str:
    """What the suite ran with: the plant, the strategy source, the controllers and the faults."""
    config = suite.jobs[0].config if suite.jobs else None
    if config is None:
        return ""
    faults = config.faults
    return (f"plant {config.plant}, strategy {config.strategy}, controller"
            f"{'s' if len(controllers) > 1 else ''} {', '.join(controllers) or config.controller}"
            f"{', faults ' + str(faults) if faults.any else ', no faults'}")


def suite_page_html(folder: Path, suite: Suite | None = None) -> str:
    """The page of a suite's report folder (summary.json, metrics.csv and plots/ must be there)."""
    s = read_json_object(folder / "summary.json", "suite summary", "a suite's page", "a suite's summary")
    rows = read_metrics_rows(folder)
    controllers = s.get("controllers") if isinstance(s.get("controllers"), dict) else {}
    compared = len(controllers) > 1 or bool(suite is not None and suite.controllers)
    name = suite.name if suite is not None else str(s.get("suite", folder.name))
    description = suite.description if suite is not None else _description(folder)
    plots = _plots(folder)
    rate = s.get("success_rate")
    everything = isinstance(rate, int | float) and rate == 1
    keeps_runs = suite.keep_runs if suite is not None else (folder / RUNS_DIR).is_dir()
    parts = [
        f"<h1>Suite <code>{esc(name)}</code> {badge(everything, f'success {_pct(rate)}')}</h1>",
        f'<p class="lead">{esc(description)}</p>' if description else "",
        f"<p>{esc(settings_line(suite, controllers))}.</p>" if suite is not None and suite.jobs else "",
        ('<nav><a href="#summary">Summary</a>'
         + ('<a href="#controllers">Controllers</a>' if compared else "")
         + '<a href="#plots">Plots</a><a href="#scenarios">Scenarios</a><a href="#files">Files</a></nav>'),
        '<section id="summary"><h2>Summary</h2>', key_value_table(suite_summary_rows(s)), "</section>",
    ]
    if compared:
        parts += ['<section id="controllers"><h2>Controllers</h2>', comparison_table(controllers)]
        if COMPARISON_PLOT in plots:
            parts.append(image_figure(folder, f"{PLOTS_DIR}/{COMPARISON_PLOT}",
                                      PLOT_CAPTIONS[COMPARISON_PLOT]))
        parts.append("</section>")
    shown = [p for p in plots if not (compared and p == COMPARISON_PLOT)]
    figures = "".join(image_figure(folder, f"{PLOTS_DIR}/{p}", PLOT_CAPTIONS.get(p, p)) for p in shown)
    parts += ['<section id="plots"><h2>Plots</h2>',
              f'<div class="figures">{figures}</div>' if shown else '<p class="note">No plots in plots/.</p>',
              "</section>"]
    runs_note = ("Each row links to its result file, and to its run's page, video and figures where the "
                 "suite kept them." if keeps_runs else
                 "This suite does not keep its runs (<code>keep_runs = false</code>): each row links to its "
                 "result file only.")
    parts += ['<section id="scenarios"><h2>Scenarios</h2>', f"<p>{runs_note}</p>",
              scenario_table(folder, rows, compared)]
    causes, failed = s.get("unsuccessful_causes") or {}, s.get("failed_scenarios") or {}
    if causes:
        parts += ["<h3>Unsuccessful</h3><ul>",
                  *(f"<li><code>{esc(k)}</code>: {esc(v)}</li>" for k, v in causes.items()), "</ul>"]
    if failed:
        parts += ["<h3>Failed and crashed</h3><ul>",
                  *(f"<li><code>{esc(k)}</code>: {esc(str(e).splitlines()[0] if e else '-')}</li>"
                    for k, e in failed.items()),
                  "</ul><p>Tracebacks of crashes are in each scenario's result file.</p>"]
    parts += ["</section>", '<section id="files"><h2>Files</h2><ul class="files">',
              *(f"<li>{link(f, f)}</li>" for f in SUITE_FILES if (folder / f).is_file()), "</ul></section>"]
    return page(f"rlcr suite {name}", "\n".join(p for p in parts if p))


def write_suite_page(folder: str | Path, suite: Suite | None = None) -> Path:
    """Write `report.html` into the suite's report folder `folder`; returns its path."""
    folder = Path(folder)
    return write_page(suite_page_html(folder, suite), folder / REPORT_PAGE)
