"""RESULTS.md of ``gdm_benchmark``: the paper's Table I layout filled with our measured runs, plus the paper's numbers.

Where the folder the report goes to holds the component benchmarks' pages (the checkout's benchmarks/: node/,
soak/, imagine/ ... each made by the command it states), the report copies their current tables and lists them;
it reads nothing else there, and nothing of the checkout the package was installed from.
"""
from __future__ import annotations

import os
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterable

from gdm_ros.metrics import (ISOLATED_DISTANCE, LATERAL_ABOVE_ROAD, STATION_SPACING, TOWER_HEIGHT,
                             TOWER_RADIUS)
from gdm_ros.provenance import git_commit, machine

#: Table I of the paper (KITTI-360, RTX 3060 Ti): (sequence, km, mode) -> (CD, IoU 6, IoU 4, IoU 2, seconds).
PAPER_TABLE = {
    ('I', 6.4, 1): (3.5, 61.3, 50.5, 36.6, 886), ('I', 6.4, 2): (3.3, 64.5, 51.9, 37.4, 884),
    ('I', 6.4, 3): (2.4, 66.3, 53.8, 38.9, 878),
    ('II', 4.7, 1): (6.8, 47.5, 38.2, 24.8, 565), ('II', 4.7, 2): (5.9, 49.9, 40.8, 23.7, 570),
    ('II', 4.7, 3): (3.5, 63.0, 52.9, 30.9, 581),
    ('III', 1.2, 1): (5.2, 42.4, 34.0, 17.0, 176), ('III', 1.2, 2): (4.7, 45.3, 39.2, 23.5, 159),
    ('III', 1.2, 3): (3.6, 51.2, 48.5, 28.9, 179),
}

#: The methods in table order, with their labels: the one list of the benchmark's methods (the CLI offers the
#: ones run on every sequence). ``ground_truth`` is the reference row.
METHOD_LABELS = {
    'ground_truth': 'ground truth (its own values)', 'gdm': 'GDM (ours, fast sampler)',
    'centroids': 'stage-1 centroids only', 'extrusion': 'corridor extrusion',
}
#: The methods a benchmark run can be asked for on every sequence and mode.
SEQUENCE_METHODS = ('gdm', 'centroids', 'extrusion')


def _pct(value: float | None, digits: int = 1) -> str:
    return 'n/a' if value is None or value != value else f'{100 * value:.{digits}f}'


def _num(value: float | None, digits: int = 2) -> str:
    return 'n/a' if value is None or value != value else f'{value:.{digits}f}'


def _row(r: dict[str, Any], first: bool, ratio: str) -> str:
    label = METHOD_LABELS.get(r['method'], r['method'])
    seq = f"{r['sequence']} | {r['length_km']:.2f} km" if first else ' | '
    mode = '-' if r.get('mode') is None else r['mode']
    bands = ' / '.join(_pct(r.get(f'height_band_{k}'), 0) for k in range(5))
    return (f"| {seq} | {mode} | {label} | {_num(r.get('cd'))} | {_pct(r.get('iou_6'))} | {_pct(r.get('iou_4'))} | "
            f"{_pct(r.get('iou_2'))} | {_num(r.get('seconds'), 1)} | {_num(r.get('s_per_km'))} | "
            f"{_pct(r.get('swept_volume'), 2)} | {_pct(r.get('road_share'))} | {_pct(r.get('above_3m'))} | "
            f"{_num(r.get('height_w1'))} | {bands} | {_num(r.get('lateral_w1'))} | {_pct(r.get('towers_share'), 2)} | "
            f"{_pct(r.get('isolated_share'), 2)} | {ratio} |")


def mode_ratio(r: dict[str, Any], results: list[dict[str, Any]]) -> str:
    """The CD of a Mode 3 row over the CD of the same method's Mode 1 row of its sequence (what the sparse
    returns are worth: below 1 when they help), two decimals; 'n/a' without that Mode 1 row and '-' for the rows
    of other modes and the ground truth."""
    if r.get('mode') != 3:
        return '-'
    mode1 = [o for o in results if o.get('mode') == 1 and o['sequence'] == r['sequence']
             and o['method'] == r['method']]
    if not mode1 or not mode1[0].get('cd') or r.get('cd') is None:
        return 'n/a'
    return _num(r['cd'] / mode1[0]['cd'])


def results_table(results: Iterable[dict[str, Any]]) -> str:
    """Our Table I plus the plausibility and layout columns: one block of rows per sequence, the ground truth's
    own values first, then modes in order, methods in :data:`METHOD_LABELS` order."""
    order = {m: i for i, m in enumerate(METHOD_LABELS)}
    names = ['I', 'II', 'III', 'quick']
    rows = sorted(results, key=lambda r: (names.index(r['sequence']) if r['sequence'] in names else 9,
                                          r['sequence'], -1 if r.get('mode') is None else r['mode'],
                                          order.get(r['method'], 9)))
    lines = ['| Seq. | Path distance | Mode | Method | CD avg. [m] | IoU 6 m [%] | IoU 4 m [%] | IoU 2 m [%] '
             '| Completion time [s] | s/km | swept volume [%] | road at path [%] | > 3 m [%] | height W1 [m] '
             '| height bands [%] | lateral W1 [m] | towers [%] | isolated [%] | CD Mode 3 / Mode 1 |',
             '|' + '---|' * 19]
    seen = set()
    for r in rows:
        lines.append(_row(r, r['sequence'] not in seen, mode_ratio(r, rows)))
        seen.add(r['sequence'])
    return '\n'.join(lines)


def plausibility_legend(vehicle_half_width: float, vehicle_height: float) -> str:
    """What the plausibility columns of :func:`results_table` measure."""
    return ('Plausibility columns (gdm_ros/metrics.py), heights above the road under the nearest path '
            f'station (every {STATION_SPACING:g} m): *swept volume*: share of the points within '
            f'{vehicle_half_width:g} m of the path horizontally and 0.3-{vehicle_height:g} m above the road, '
            'where the vehicle itself drove (config `vehicle`); *road at path*: of the points within 3 m of the '
            'path, the share within 0.5 m of the road; *> 3 m*: share 3 m or more above the road; *height W1*: 1-D '
            "Wasserstein distance between the map's and the ground truth's heights; *height bands*: shares below "
            '-0.5 / -0.5..0.5 / 0.5..3 / 3..10 / above 10 m. Layout columns: *lateral W1*: the same '
            'distance between the horizontal distances from the path of the points more than '
            f'{LATERAL_ABOVE_ROAD:g} m above the road (where structure stands; n/a where a side has none); '
            f'*towers*: share of all points more than {TOWER_HEIGHT:g} m above the road within {TOWER_RADIUS:g} m '
            f'of the path; *isolated*: share of the points whose nearest other point is farther than '
            f'{ISOLATED_DISTANCE:g} m (floaters); *CD Mode 3 / Mode 1*: the Mode 3 CD over the same method\'s '
            'Mode 1 CD on the sequence (what the sparse returns are worth; below 1 when they help). The '
            'ground-truth row of each sequence holds its own values.')


def paper_table() -> str:
    """The paper's Table I, for reference only."""
    lines = ['| Seq. | Path distance | Mode | CD avg. [m] | IoU 6 m [%] | IoU 4 m [%] | IoU 2 m [%] '
             '| Completion time [s] |',
             '|---|---|---|---|---|---|---|---|']
    for (seq, km, mode), (cd, i6, i4, i2, t) in PAPER_TABLE.items():
        lines.append(f'| {seq} | {km} km | {mode} | {cd} | {i6} | {i4} | {i2} | {t} |')
    return '\n'.join(lines)


def node_table(r: dict[str, Any]) -> str:
    """One run of benchmarks/node/bench_node.py (its ``--json``) as a markdown table, each measure beside the goal the
    node is held to (tile latency p95 <= 1 s, an input that never backs up, peak RSS <= 1 GiB, exit within 2 s)."""
    def trio(stats: dict[str, float] | None, fmt: str = '{:.2f}') -> str:
        return 'n/a' if stats is None else ' / '.join(fmt.format(stats[k]) for k in ('p50', 'p95', 'max'))

    lat = r['latency_s']
    met = lat is not None and lat['p95'] <= 1.0
    complete = r['merged'] == r['poses'] and r['tiles'] >= r['tiles_expected']
    return '\n'.join([
        '| measure | result | goal |', '|---|---|---|',
        f"| drive | {r['length_km']:g} km at {r['speed']:g} m/s, nav_msgs/Path at {r['rate']:g} Hz "
        f"(sliding window of {r['window']} poses), {r['wall_s']:.0f} s wall | |",
        f"| node | `imagine_node` console script in its own process; {r['model']} ({r['checkpoint']}), "
        f"Mode {r['mode']}, {r['sampler']} {r['steps']} steps, {r['points_per_meter']:g} points/m, "
        f"{r['tile_length']:g} m tiles | |",
        f"| tiles received | {r['tiles']} (drive needs {r['tiles_expected']}), {r['points']:,} points | |",
        f"| tile latency (path message that completed the tile -> tile received), p50 / p95 / max | "
        f"{trio(lat)} s | p95 <= 1 s: {'met' if met else '**not met**'} |",
        f"| node log: tile due -> on the wire, p50 / p95 / max | {trio(r['node_latency_s'])} s | |",
        f"| node log: generation per tile, p50 / p95 / max | {trio(r['generation_s'])} s | |",
        f"| poses in the node's track at shutdown | {r['merged']:,} of {r['poses']:,} "
        f"({r['track_m']:.0f} m); {r['warnings']} warnings | input never backs up: "
        f"{'met' if complete else '**not met**'} |",
        f"| peak RSS of the node process (VmHWM) | {r['rss_mib']:.0f} MiB | <= 1 GiB: "
        f"{'met' if r['rss_mib'] <= 1024 else '**not met**'} |",
        f"| SIGINT -> exit | {r['exit_s']:.2f} s, exit code {r['exit_code']} | within 2 s: "
        f"{'met' if r['exit_s'] <= 2.0 and r['exit_code'] == 0 else '**not met**'} |",
        f"| machine | {r['cpus']} CPUs; load average (1/5/15 min) before "
        + ' / '.join(f'{x:.1f}' for x in r['load_before']) + ', after '
        + ' / '.join(f'{x:.1f}' for x in r['load_after']) + ' | |',
    ])


def page_sections(page: Path, headings: tuple[str, ...]) -> list[str]:
    """The ``## `` sections of a markdown ``page`` whose heading starts with one of ``headings``, one level down
    (``### ``), blank lines collapsed; [] when the page or the sections are absent."""
    if not page.exists():
        return []
    out: list[str] = []
    keep = False
    for line in page.read_text().splitlines():
        if line.startswith('## '):
            keep = line.startswith(headings)
            if keep:
                out += [f'#{line}', '']
            continue
        if keep and line:
            out.append(line)
        elif keep and out[-1]:
            out.append('')
    return out + ([''] if out and out[-1] else [])


def node_section(folder: Path) -> list[str]:
    """The imagine_node benchmark: the "Current runs" of ``RESULTS.md`` in ``folder`` (benchmarks/node/), each
    table as benchmarks/node/bench_node.py printed it under the command that made it."""
    runs = page_sections(folder / 'RESULTS.md', ('## Current runs',))
    if not runs:
        return []
    return ['## imagine_node online on a simulated drive', '',
            f'Copied from `{folder.name}/RESULTS.md`, where the benchmark and earlier runs are explained; the load '
            "average says whether the machine was idle. The node's cost depends on the size of its network, not on "
            'its weights: the checkpoint named is the file that ran.', '', *runs[2:]]


def soak_section(folder: Path) -> list[str]:
    """The soak's goal verdicts and per-distance rows, copied from ``RESULTS.md`` in ``folder`` (which
    benchmarks/soak/bench_soak.py writes, with the command that made it): one source for both files."""
    path = folder / 'RESULTS.md'
    if not path.exists():
        return []
    lines = path.read_text().splitlines()
    title = next((line.lstrip('# ') for line in lines if line.startswith('# ')), 'imagine_node soak')
    command = next((line for line in lines if line.startswith('.venv/bin/python benchmarks/soak/')), '')
    code = next((line for line in lines if line.startswith('Code: ')), '')  # the node code it ran, not this file's
    out = [f'## {title}', '',
           f'Copied from `{folder.name}/RESULTS.md` (made by `{command}`), where the corrections, the node\'s '
           'own account and the run\'s conditions follow.' + (f' {code}' if code else ''), '']
    return out + page_sections(path, ('## Goals', '## Per '))


def long_path_section(folder: Path) -> list[str]:
    """``gdm_imagine`` on long paths: the "Peak RSS" sections of ``RESULTS.md`` in ``folder``
    (benchmarks/imagine/), each with the benchmarks/imagine/long_path.py command that made it."""
    tables = page_sections(folder / 'RESULTS.md', ('## Peak RSS',))
    if not tables:
        return []
    return ['## gdm_imagine on long paths', '',
            f'Copied from `{folder.name}/RESULTS.md`, where the path, the measurement and how to read it are.', '',
            *tables]


#: The component benchmarks' pages (relative to the report's folder) listed at the end of the report.
COMPONENT_PAGES = (
    ('node/RESULTS.md', 'imagine_node on a simulated drive: the commands, how to read them, earlier runs and the '
                        '50-stop run.'),
    ('soak/RESULTS.md', 'the long drive with loop closures, relocalisations and a kill -9 (soak/README.md: the '
                        'harness and its checks).'),
    ('imagine/RESULTS.md', 'gdm_imagine on 20 and 200 km paths: peak RSS and s/km.'),
    ('memory/README.md', "the online map's memory against distance, without ROS."),
    ('drift/RESULTS.md', 'real KITTI 00 SLAM estimates replayed online, corrected by the truth.'),
    ('revisits/RESULTS.md', 'streets driven twice: the map on the road the robot drove.'),
    ('model/README.md', 'the denoiser candidates compared, sampler speed and quality, and its tools.'),
    ('synth/STATS.md', 'statistics and pictures of the synthetic street worlds.'),
)


def component_index(folder: Path) -> list[str]:
    """The component benchmarks' pages present in ``folder``, each with what it holds ([] when none is)."""
    pages = [(name, what) for name, what in COMPONENT_PAGES if (folder / name).exists()]
    if not pages:
        return []
    return ['## Component benchmarks (each made by its own command, stated in its file)', '',
            *(f'- [`{name}`]({name}): {what}' for name, what in pages), '']


def write_results(path: Path, results: list[dict[str, Any]], *, command: str, checkpoint: str, data_note: str,
                  legend: str = '', extra_sections: Iterable[str] = (), commit: str | None = None) -> None:
    """Write RESULTS.md (``legend``: a paragraph under the main table, e.g. :func:`plausibility_legend`), with the
    sections of the component pages found beside it (:func:`node_section`, :func:`soak_section`,
    :func:`long_path_section`, :func:`component_index`). ``commit``: the code the runs used, taken when they
    started (default: now; by the end the run's own pictures make the tree differ from its commit)."""
    folder = Path(path).parent
    stamp = datetime.now(timezone.utc).strftime('%Y-%m-%d %H:%M UTC')
    text = [
        '# Benchmark results', '',
        f'Regenerate everything in this file (numbers and pictures): `{command}`', '',
        f'- Commit: `{commit or git_commit(short=True)}`; run finished {stamp}',
        f'- Machine: {machine()}; load average when the report was written (1/5/15 min): '
        + ' / '.join(f'{x:.1f}' for x in os.getloadavg()) + ' (above 2 means other jobs shared the cores)',
        f'- Checkpoint: `{checkpoint}`',
        f'- Data: {data_note}',
        '- Completion time: wall time of the whole generation of the sequence, measured in this run. '
        'Times on this shared 2-core machine are noisy: compare ratios within one run, not across runs.', '',
        '## Table I layout, our data, with plausibility', '', results_table(results), '', legend, '',
        "## The paper's Table I (KITTI-360, RTX 3060 Ti), for reference", '',
        'Different data (real KITTI-360 vs our synthetic street worlds) and different hardware: the numbers are '
        'not comparable one to one; the layout is the same.', '', paper_table(), '',
    ]
    text.extend(extra_sections)
    text.extend(node_section(folder / 'node'))
    text.extend(soak_section(folder / 'soak'))
    text.extend(long_path_section(folder / 'imagine'))
    text.extend(component_index(folder))
    Path(path).write_text('\n'.join(text) + '\n')
