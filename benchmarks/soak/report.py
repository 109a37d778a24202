"""RESULTS.md and the RSS / latency picture of a soak run (from :func:`measure.analyse`'s record).

Run as a script, it renders a run's ``--json`` again (after a change to this file, without driving again), here
of a run made with ``--json /tmp/soak.json``::

    .venv/bin/python benchmarks/soak/report.py /tmp/soak.json benchmarks/soak/RESULTS.md
"""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

GIB = 1024.0


def _f(value: float | None, fmt: str = '.2f') -> str:
    return '-' if value is None else format(value, fmt)


def goals(r: dict[str, Any]) -> list[tuple[str, str, str]]:
    """(goal, measured, verdict) of issue 15's soak acceptance line, judged on this run only."""
    km = r['args']['length'] / 1000
    full = km >= 100
    peak = max((s['hwm_mib'] for s in r['rss'] if s['hwm_mib'] == s['hwm_mib']), default=None)
    lat = r['latency_s']
    lost = r['lost']
    exact = (r['doubled']['journal'] or {}).get('doubled')
    fixes = r['corrections']
    slowest = max((c['tiles_s'] for c in fixes if c['tiles_s'] is not None), default=None)
    fixes = [c for c in fixes if not c['node_down']]
    unfollowed = sum(c['tiles_s'] is None for c in fixes)
    lane = lost.get('lane') or {}
    return [
        ('peak RSS <= 1.5 GiB at 100 km', f'{_f(peak, ".0f")} MiB over {km:g} km',
         ('met' if peak is not None and peak <= 1.5 * GIB else 'not met') if full else 'not run yet (100 km)'),
        ('tile latency p95 <= 1 s', f'p95 {_f(lat and lat["p95"])} s over {km:g} km',
         'met' if lat and lat['p95'] <= 1.0 else 'not met'),
        ('0 tiles lost', f'{lost["not_received"]} published but not received; {lost["uncovered_m"]:.0f} m of the '
         f'route uncovered in {len(lost["gaps"])} gap(s)',
         'met' if lost['not_received'] == 0 and not lost['gaps'] else 'not met'),
        ('no hole in the lane after the closures (seam check)',
         f'widest distance from the lane to the map {_f(lane.get("widest_m"))} m; {len(lane.get("holes", []))} '
         f'stretch(es) with none within 1 m', 'met' if lane.get('widest_m') is not None and not lane['holes']
         else ('not measured' if lane.get('widest_m') is None else 'not met')),
        ('0 cells mapped twice', f'journal: {_f(exact, "d") if exact is not None else "not measured"}; wire '
         f'estimate {r["doubled"]["wire_estimate"]} of {r["doubled"]["wire_cells"]} cells',
         'not measured' if exact is None else ('met' if exact == 0 else 'not met')),
        ('every correction on the wire within 5 s', f'{len(fixes)} closures, slowest complete one {_f(slowest)} s, '
         f'{unfollowed} never complete here (replaced tiles missing or no correction line)',
         'met' if fixes and unfollowed == 0 and slowest is not None and slowest <= 5.0
         else ('no closures' if not fixes else 'not met')),
    ]


def markdown(r: dict[str, Any]) -> str:
    a = r['args']
    km = a['length'] / 1000
    lines = [
        f'# imagine_node soak: a {km:g} km run' + ('' if km >= 100 else ' (the 100 km run: not run yet)'),
        '',
        'Made by `benchmarks/soak/bench_soak.py` (see its docstring and `measure.py` for the definitions; what the '
        'runs showed, with the node\'s log lines: `README.md` here):',
        '', '```bash', r['command'], '```', '',
        *([] if km >= 100 else ['The 100 km run (not run yet; 83 min of driving at 20 m/s):', '', '```bash',
                                '.venv/bin/python benchmarks/soak/bench_soak.py --length 100000 '
                                '--markdown benchmarks/soak/RESULTS.md',
                                '```', '']),
        f'Node: its console script in its own process, Mode {a["mode"]}, {r["checkpoint"]}, '
        f'{a["sparse_per_150m"]} sparse returns per 150 m, {a["tile_length"]:g} m tiles. Drive: {km:g} km at '
        f'{a["speed"]:g} m/s (real time), a {a["window"]}-pose sliding-window nav_msgs/Path at {a["rate"]:g} Hz of '
        f'a drifting estimate; a loop closure (corrected full history) every {a["closure_every"]:g} m; '
        f'relocalisation jumps of {a["jump"]:g} m at {", ".join(f"{j:.2f}" for j in r["jumps_km"]) or "-"} km; '
        f'{r["sent"]["dropped"]} path messages dropped and {r["sent"]["reordered"]} reordered of '
        f'{r["poses"]} (the publishing loop fell behind its schedule by {r["driver_late_s"]:.2f} s at most); '
        f'{r["sent"]["node down"]} not sent while no node ran; kill -9 at '
        + (f'{a["kill_at"]:.0%} of the drive, restart on the journal.' if a['kill_at'] > 0 else 'none (--kill-at 0).'),
        f'Code: {r.get("commit", "not recorded")}.',
        f'Machine: {r["cpus"]} CPUs, shared; load average before {", ".join(f"{x:.1f}" for x in r["load_before"])}'
        f', after {", ".join(f"{x:.1f}" for x in r["load_after"])}. Wall time {r["wall_s"]:.0f} s.',
        '', '## Goals (issue 15, item 4), judged on this run', '',
        '| goal | measured | verdict |', '|---|---|---|',
        *[f'| {g} | {m} | {v} |' for g, m, v in goals(r)],
        '', f'## Per {a["row_every"] / 1000:g} km', '',
        '| km | VmRSS at end [MiB] | VmHWM [MiB] | tiles | catch-up | latency p50 / p95 / max [s] | closures '
        '| followed | slowest [s] |', '|---|---|---|---|---|---|---|---|---|',
    ]
    for row in r['rows']:
        lat = row['latency_s'] or {}
        lines.append(f'| {row["from_km"]:g}-{row["to_km"]:g} | {_f(row["rss_mib"], ".0f")} | '
                     f'{_f(row["hwm_mib"], ".0f")} | {row["tiles"]} | {row["catch_up"]} | '
                     f'{_f(lat.get("p50"))} / {_f(lat.get("p95"))} / {_f(lat.get("max"))} | {row["corrections"]} | '
                     f'{row["corrections_followed"]} | {_f(row["correction_max_s"])} |')
    lines += _totals(r) + _corrections(r) + _node(r)
    return '\n'.join(lines) + '\n'


def _totals(r: dict[str, Any]) -> list[str]:
    lat, lost, dbl = r['latency_s'] or {}, r['lost'], r['doubled']
    out = ['', '## Totals', '',
           f'- tiles: {r["tiles_received"]} received, {lost["published"]} published per the node\'s log; '
           f'{r["replacements_received"]} replacements received; {r["catch_up"]["tiles"]} catch-up tiles after the '
           f'restart (latency up to {_f(r["catch_up"]["max_latency_s"])} s, not in the percentiles)',
           f'- tile latency p50 / p95 / max: {_f(lat.get("p50"))} / {_f(lat.get("p95"))} / {_f(lat.get("max"))} s '
           f'over {lat.get("n", 0)} tiles',
           f'- route not covered by any received tile: {lost["uncovered_m"]:.0f} m']
    out += [f'  - {g["length_m"]:.0f} m from {g["from_km"]:.3f} km' + (f' (near: {"; ".join(g["near"])})'
                                                                      if g['near'] else '') for g in lost['gaps']]
    lane = lost.get('lane') or {}
    out.append(f'- the lane (the route and 1.5 m either side) against the map: widest distance to a map point '
               f'{_f(lane.get("widest_m"))} m; stretches with none within 1 m: {len(lane.get("holes", []))}')
    out += [f'  - {h["length_m"]:.0f} m from {h["from_km"]:.3f} km, {h["widest_m"]:.2f} m' for h in
            lane.get('holes', [])[:10]]
    j = dbl['journal']
    out.append('- cells mapped twice: ' + ('no journal in this run' if j is None else
                                          j.get('error') or f'{j["doubled"]} of {j["cells"]} cells in the journal\'s '
                                          f'{j["tiles"]} current tiles (and {j["two_centroids_in_a_cell"]} '
                                          'cells where a moved tile holds two of its own centroids)')
               + f'; wire estimate {dbl["wire_estimate"]} (see measure.py)')
    out.append(f'- node exit after SIGINT: {r["exit_s"]:.2f} s, status {r["exit_code"]}; events: '
               + '; '.join(f'{e["what"]} at {e["km"]:.2f} km' for e in r['events']))
    return out


def _corrections(r: dict[str, Any]) -> list[str]:
    out = ['', '## Loop closures', '',
           '| km | estimate moved up to [m] | tiles announced (moved + again) | replacements here | all here after '
           '[s] | its last published by the node after [s] | ... in this process\'s middleware after [s] | map '
           'after [s] | node\'s log line after [s] | last replacement here after [s] |',
           '|---|---|---|---|---|---|---|---|---|---|']
    for c in r['corrections']:
        down = ' (no node: killed)' if c['node_down'] else ''
        out.append(f'| {c["km"]:.1f}{down} | {c["moved_m"]:.1f} | {c["moved"]} + {c["again"]} '
                   f'({c["announced"]} line(s)) | {c["replacements_received"]} | {_f(c["tiles_s"])} | '
                   f'{_f(c.get("published_s"))} | {_f(c.get("delivered_s"))} | {_f(c["map_s"])} | '
                   f'{_f(c.get("node_line_s"))} | {_f(c.get("last_replacement_s"))} |'
                   + (f' rejected: {c["rejected"][0]}' if c['rejected'] else ''))
    return out


def _node(r: dict[str, Any]) -> list[str]:
    n = r['node']
    gen, wire, span = (n[k] or {} for k in ('generation_s', 'due_to_wire_s', 'metres_per_tile_message'))
    out = ['', '## The node\'s own account', '', f'- shutdown line: `{n["stop_line"]}`',
           f'- per tile message (its log): generation p50 / p95 / max {_f(gen.get("p50"))} / {_f(gen.get("p95"))} / '
           f'{_f(gen.get("max"))} s; tile due -> on the wire p50 / p95 {_f(wire.get("p50"))} / {_f(wire.get("p95"))} '
           f's; metres of track per message p50 / max {_f(span.get("p50"), ".0f")} / {_f(span.get("max"), ".0f")} '
           f'(more than one tile length: the worker fell behind and joined due tiles)',
           f'- warnings: {n["warnings"]}, by kind:']
    out += [f'  - {count} x `{kind}`' for kind, count in sorted(n['warning_kinds'].items(), key=lambda x: -x[1])]
    out += [f'- `{line}`' for line in n['relocalised'] + n['journal'] + n['errors']]
    return out


def plot(r: dict[str, Any], path: Path) -> None:
    """RSS (VmRSS, VmHWM) and tile latency against distance, one PNG."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for run in sorted({s['run'] for s in r['rss']}):
        samples = [s for s in r['rss'] if s['run'] == run]
        top.plot([s['km'] for s in samples], [s['rss_mib'] for s in samples], label=f'VmRSS, process {run + 1}')
        top.plot([s['km'] for s in samples], [s['hwm_mib'] for s in samples], '--', label=f'VmHWM, process {run + 1}')
    top.axhline(1.5 * GIB, color='r', lw=0.8, label='1.5 GiB goal')
    top.set_ylabel('node memory [MiB]')
    top.legend(fontsize=7)
    tiles = [t for t in r['tiles'] if t['latency'] is not None]
    bottom.scatter([t['km'] for t in tiles if not t['catch_up']], [t['latency'] for t in tiles if not t['catch_up']],
                   s=4, label='tile latency')
    bottom.scatter([t['km'] for t in tiles if t['catch_up']], [t['latency'] for t in tiles if t['catch_up']], s=6,
                   marker='x', label='catch-up after the restart')
    bottom.axhline(1.0, color='r', lw=0.8, label='1 s goal (p95)')
    bottom.set_yscale('log')
    bottom.set_xlabel('distance driven [km]')
    bottom.set_ylabel('latency [s]')
    bottom.legend(fontsize=7)
    fig.suptitle(f'imagine_node soak, {r["args"]["length"] / 1000:g} km')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print('usage: report.py RESULTS.json RESULTS.md', file=sys.stderr)
        return 2
    result = json.loads(Path(argv[0]).read_text())
    out = Path(argv[1])
    out.write_text(markdown(result))
    plot(result, out.with_name('soak.png'))
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1:]))
