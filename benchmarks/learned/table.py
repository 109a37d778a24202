"""Markdown table: learned centroid stage vs paper variant, from the cached runs of benchmarks/cache/.

    .venv/bin/python benchmarks/learned/table.py
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

CACHE = Path(__file__).resolve().parents[1] / 'cache'


def main() -> int:
    lines = ['| seq | mode | variant | CD [m] | CD gt->gen | CD gen->gt | IoU@6 | IoU@4 | IoU@2 | s/km | points | row |',
             '|---|---|---|---|---|---|---|---|---|---|---|---|']
    avg = {}
    # paper rows checked against the current checkpoint's fingerprints (written by the check in README.md)
    checked = Path(__file__).with_name('paper_rows.json')
    paper_rows = json.loads(checked.read_text()) if checked.is_file() else {}
    for mode in (3, 1, 2):
        for seq in ('I', 'II', 'III'):
            for method, label in (('gdm', 'paper'), ('gdm_learned', 'learned')):
                f = CACHE / seq / f'{method}_mode{mode}.json'
                if method == 'gdm' and f'{seq}/{mode}' in paper_rows:
                    r, stamp = paper_rows[f'{seq}/{mode}'], 'checked'
                elif f.is_file():
                    r = json.loads(f.read_text())
                    stamp = time.strftime('%H:%M', time.gmtime(f.stat().st_mtime))
                else:
                    continue
                lines.append(f"| {seq} | {mode} | {label} | {r['cd']:.3f} | {r['cd_gt_to_gen']:.3f} | "
                             f"{r['cd_gen_to_gt']:.3f} | {r['iou_6']:.3f} | {r['iou_4']:.3f} | {r['iou_2']:.3f} | "
                             f"{r['s_per_km']:.2f} | {r['points']:,} | {stamp} |")
                avg.setdefault((mode, label), []).append((r['cd'], r['iou_2'], r['s_per_km']))
    lines += ['', '| mode | variant | mean CD [m] | mean IoU@2 | mean s/km | sequences |', '|---|---|---|---|---|---|']
    for (mode, label), v in sorted(avg.items()):
        n = len(v)
        lines.append(f'| {mode} | {label} | {sum(x[0] for x in v) / n:.3f} | {sum(x[1] for x in v) / n:.3f} | '
                     f'{sum(x[2] for x in v) / n:.2f} | {n} |')
    for mode in (3, 1, 2):
        p, q = avg.get((mode, 'paper')), avg.get((mode, 'learned'))
        if p and q and len(p) == len(q):
            cp, cq = sum(x[0] for x in p) / len(p), sum(x[0] for x in q) / len(q)
            ip, iq = sum(x[1] for x in p) / len(p), sum(x[1] for x in q) / len(q)
            lines.append(f'\nMode {mode}: CD {100 * (cq - cp) / cp:+.1f} %, IoU@2 {100 * (iq - ip):+.1f} points '
                         '(learned vs paper, mean over the sequences)')
    print('\n'.join(lines))
    return 0


if __name__ == '__main__':
    sys.exit(main())
