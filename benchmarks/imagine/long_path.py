#!/usr/bin/env python3
"""Benchmark of ``gdm_imagine`` on long synthetic paths (not a test): peak RSS and seconds per km.

The design budget says generation memory is bounded by a tile, not by the path; issue 15's acceptance line is a
200 km straight path whose peak RSS stays within 1.2x of the 20 km peak. This script runs ``gdm_imagine`` as a
user would (its own process, the shipped checkpoint, default Mode 1 and density) on a path of each length and
measures the child from outside:

- peak RSS: ``ru_maxrss`` of the child from ``os.wait4`` (the kernel's high-water mark, nothing sampled away);
- an RSS timeline: every ``--sample`` seconds ``VmRSS`` from ``/proc/<pid>/status`` beside the size of the PLY
  being streamed, turned into the path length written so far (rows / points per metre), so growth can be read
  against distance;
- wall time and s/km, and the CLI's own summary line (generation time without start-up).

The path is a gentle sine (amplitude 30 m, wavelength 1 km, so it never crosses itself and every metre maps new
cells) or a straight line (``--shape straight``), positions every metre, z = 0, ``--ground-offset 0``.

It prints a "Peak RSS" section of markdown (the runs, the ratio of the longest path's peak to the shortest's,
judged against :data:`RSS_RATIO_GOAL`); ``--json FILE`` also keeps every run's record with its RSS timeline.
The commands behind benchmarks/imagine/RESULTS.md (whose "Peak RSS" sections ``make benchmark`` copies into
benchmarks/RESULTS.md)::

    .venv/bin/python benchmarks/imagine/long_path.py --km 20 200 -- --stage1-only --no-png
    .venv/bin/python benchmarks/imagine/long_path.py --km 20 200
"""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: the shared harness
import harness  # noqa: E402

_SUMMARY = re.compile(r'([0-9,]+) points over ([0-9.]+) km in ([0-9.]+) s')
_ROW_BYTES = 16  # x y z confidence, float32
#: The long-path memory goal of issue 15: peak RSS on 200 km within this factor of the peak on 20 km.
RSS_RATIO_GOAL = 1.2


def synthetic_path(km: float, shape: str) -> np.ndarray:
    """(N, 3) positions every metre along ``km`` kilometres: a straight line or a gentle sine."""
    x = np.arange(0.0, km * 1000.0 + 0.5, 1.0)
    y = np.zeros_like(x) if shape == 'straight' else 30.0 * np.sin(2.0 * np.pi * x / 1000.0)
    return np.stack([x, y, np.zeros_like(x)], axis=1)


def _rows_written(ply: Path) -> int:
    """Rows the streamed PLY holds so far (from its size; the header is a few hundred bytes)."""
    try:
        raw_size = ply.stat().st_size
        with open(ply, 'rb') as fh:
            head = fh.read(1024)
    except OSError:
        return 0
    end = head.find(b'end_header\n')
    return 0 if end < 0 else max(0, raw_size - end - len(b'end_header\n')) // _ROW_BYTES


def run_one(km: float, shape: str, workdir: Path, extra: list[str], sample: float,
            points_per_meter: float) -> dict[str, Any]:
    """Run ``gdm_imagine`` on one path and measure it (see the module docstring)."""
    path_file = workdir / f'path_{km:g}km.npy'
    np.save(path_file, synthetic_path(km, shape))
    ply = workdir / f'map_{km:g}km.ply'
    cmd = [sys.executable, '-m', 'gdm_ros.cli.imagine', str(path_file), '-o', str(ply), '--quiet',
           '--ground-offset', '0', *extra]
    t0 = time.perf_counter()
    log = workdir / f'gdm_imagine_{km:g}km.log'
    with open(log, 'w') as out:
        child = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT)
        timeline = []
        while True:
            pid, status, usage = os.wait4(child.pid, os.WNOHANG)
            if pid:
                break
            rss = harness.status_mib(child.pid)[0]
            if rss == rss:  # NaN: /proc could not tell
                timeline.append({'t': round(time.perf_counter() - t0, 1), 'rss_mb': round(rss, 1),
                                 'km_written': round(_rows_written(ply) / points_per_meter / 1000.0, 3)})
            time.sleep(sample)
    wall = time.perf_counter() - t0
    child.returncode = os.waitstatus_to_exitcode(status)  # reaped by wait4: tell Popen, which did not see it
    text = log.read_text()
    summary = _SUMMARY.search(text)
    result: dict[str, Any] = {
        'km': km, 'shape': shape, 'command': ' '.join(cmd[1:]), 'returncode': child.returncode,
        'wall_s': round(wall, 1), 's_per_km_wall': round(wall / km, 2),
        'peak_rss_mb': round(usage.ru_maxrss / 1024.0, 1),  # Linux: kilobytes
        'cpu_s': round(usage.ru_utime + usage.ru_stime, 1),
        'ply_bytes': ply.stat().st_size if ply.exists() else 0, 'timeline': timeline,
        'output_tail': text[-2000:],
    }
    if summary:
        result.update(points=int(summary.group(1).replace(',', '')), generation_s=float(summary.group(3)),
                      s_per_km=round(float(summary.group(3)) / float(summary.group(2)), 2))
    return result


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns 0 when every run exited 0."""
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--km', type=float, nargs='+', default=[20.0, 200.0], help='path lengths to run [km]')
    p.add_argument('--shape', choices=('sine', 'straight'), default='sine')
    p.add_argument('--json', type=Path, default=None, help='also write every run with its RSS timeline here')
    p.add_argument('--workdir', type=Path, default=None,
                   help='where the paths, PLYs and logs go (default: a temporary folder, removed afterwards)')
    p.add_argument('--keep', action='store_true', help='keep the PLYs (200 km: about 1 GB)')
    p.add_argument('--sample', type=float, default=2.0, help='RSS timeline period [s]')
    p.add_argument('--points-per-meter', type=float, default=333.3, help='density passed to gdm_imagine')
    p.add_argument('gdm_imagine_args', nargs='*', help='more gdm_imagine options, after --')
    args = p.parse_args(argv)
    extra = ['--points-per-meter', str(args.points_per_meter), *args.gdm_imagine_args]
    with tempfile.TemporaryDirectory(prefix='gdm_long_path_') as tmp:
        workdir = args.workdir or Path(tmp)
        workdir.mkdir(parents=True, exist_ok=True)
        runs = []
        for km in args.km:
            run = run_one(km, args.shape, workdir, extra, args.sample, args.points_per_meter)
            if not args.keep:
                (workdir / f'map_{km:g}km.ply').unlink(missing_ok=True)
            runs.append(run)
            print(f"{km:g} km: rc {run['returncode']}, peak RSS {run['peak_rss_mb']:.0f} MB, "
                  f"{run.get('s_per_km', float('nan')):.2f} s/km generation, {run['wall_s']:.0f} s wall",
                  flush=True)
    report: dict[str, Any] = {'commit': harness.commit(), 'machine': harness.machine(),
                              'load_average_at_end': os.getloadavg(), 'runs': runs}
    peaks = {r['km']: r['peak_rss_mb'] for r in runs if r['returncode'] == 0}
    if len(peaks) >= 2:
        short, long = min(peaks), max(peaks)
        report['peak_rss_ratio'] = {'short_km': short, 'long_km': long,
                                    'ratio': round(peaks[long] / peaks[short], 3)}
    print()
    print(markdown(report, harness.command_line('benchmarks/imagine/long_path.py', argv)))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1) + '\n')
        print(f'-> {args.json}')
    return 0 if all(r['returncode'] == 0 for r in runs) else 1


def markdown(report: dict[str, Any], command: str) -> str:
    """The runs as a "Peak RSS" section: per path its peak RSS, points and s/km, then the ratio and its verdict."""
    runs, ratio = report['runs'], report.get('peak_rss_ratio') or {}
    stage1 = any('--stage1-only' in r['command'] for r in runs)
    # the goal is about gdm_imagine as users run it; stage 1 alone (a small fixed part) is the stress case
    lines = [f"## Peak RSS, {'stage 1 only' if stage1 else 'the shipped model'}", '',
             f"Made by `{command}` (commit `{report['commit']}`; {report['machine']}; load average at the end "
             + ' / '.join(f'{x:.1f}' for x in report['load_average_at_end']) + '):', '',
             '| path | peak RSS (ru_maxrss) | points written | generation | wall time |', '|---|---|---|---|---|']
    lines += [f"| {r['km']:g} km | {r['peak_rss_mb']:.1f} MB | {r.get('points', 0):,} | "
              f"{r.get('s_per_km', float('nan')):.2f} s/km | {r['wall_s']:.0f} s |" for r in runs]
    if 'ratio' in ratio:
        met = 'met' if ratio['ratio'] <= RSS_RATIO_GOAL else '**not met**'
        verdict = ('no goal: a stress case, the goal is judged with the model' if stage1 else
                   f'goal <= {RSS_RATIO_GOAL:g}: {met}')
        lines += ['', f"Peak RSS {ratio['long_km']:g} km / {ratio['short_km']:g} km: {ratio['ratio']:.2f} ({verdict})."]
    return '\n'.join(lines) + '\n'


if __name__ == '__main__':
    sys.exit(main())
