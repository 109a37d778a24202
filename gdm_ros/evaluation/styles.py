"""The held-out drives per street style and per sensor profile: the benchmark's section after Table I.

The drives of the ``validation`` and ``test_iv`` splits (:data:`~gdm_ros.datasets.synth.world.SPLITS`) are scored
block by block: every 150 m block map of ``gdm_blocks`` is a sequence of its own (the block's points as its ground
truth and its sparse returns), run and cached like the Table I runs. Its path is the drive's, from the block's
radius (40 m) before its start to as far past its end, and only the map within that radius of the block's own path
is scored, the rule the ground truth was cut by: a fifth of a block's ground truth lies past the ends of its path,
which the block's own stations never map but a drive (the Table I sequences) does. A block belongs to the style of
the stretch (``gdm_world.yaml``, ``stretches`` of the drive) holding the larger share of its arc length; blocks that
straddle two stretches are attributed that way and counted in the table. A profile's rows hold every block of the
drives seen by that profile. Mode 3 runs over several sparse draws; each figure is the mean over the group's blocks,
and for Mode 3 the mean over the draws with the lowest and highest draw beside it.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from gdm_ros.datasets.blocks import block_radius, list_blocks, load_block
from gdm_ros.datasets.kitti360 import Kitti360Drive, drive_name
from gdm_ros.datasets.scan_draws import ScanDraw, stretch_maps
from gdm_ros.datasets.synth.world import RECIPES, SPLITS
from gdm_ros.evaluation.report import METHOD_LABELS
from gdm_ros.evaluation.sequences import Sequence
from gdm_ros.stage1.paths import arc_length

#: The held-out splits the section reports, with their headings.
HELD_OUT_SPLITS = {'validation': 'Validation (styles and sensor profile held out of training)',
                   'test_iv': 'Test IV (further held-out styles; reported, never chosen on)'}
#: The modes the section runs.
HELD_OUT_MODES = (1, 3)
#: A block whose largest style share is below this straddles two stretches (counted in the tables).
STRADDLE_SHARE = 0.99
#: The plausibility metrics' height bands (keys ``height_band_<k>`` of :meth:`gdm_ros.metrics.Plausibility.as_dict`).
BANDS = 5


@dataclass(frozen=True)
class HeldOutBlock:
    """One block of a held-out drive, ready to run.

    Attributes:
        split: 'validation' or 'test_iv'.
        sequence: the block as a sequence (named ``<drive sequence> b<index>``).
        drive_sequence: the drive's name in RECIPES ('val3', 'IV', ...).
        profile: the sensor profile that saw the drive.
        style: the style the block is attributed to.
        share: the share of the block's arc length in that style.
        s_range: the block's arc-length interval along its drive [m].
    """

    split: str
    sequence: Sequence
    drive_sequence: str
    profile: str
    style: str
    share: float
    s_range: tuple[float, float]

    @property
    def length_km(self) -> float:
        return (self.s_range[1] - self.s_range[0]) / 1000.0


def style_shares(s_range: tuple[float, float], stretches: list[dict]) -> dict[str, float]:
    """The share of each style in the arc-length interval ``s_range``, from a drive's stretch table (entries with
    ``s_start``, ``s_end``, ``style``), normalised over the part the stretches cover (they leave a station's
    spacing between each other)."""
    s0, s1 = s_range
    overlap: dict[str, float] = {}
    for st in stretches:
        length = min(s1, float(st['s_end'])) - max(s0, float(st['s_start']))
        if length > 0:
            overlap[st['style']] = overlap.get(st['style'], 0.0) + length
    total = sum(overlap.values())
    return {k: v / total for k, v in overlap.items()} if total > 0 else {}


def attribute_block(s_range: tuple[float, float], stretches: list[dict],
                    default: str = 'classic') -> tuple[str, float]:
    """The style of a block and its share: the style with the larger share (the earlier stretch on a tie);
    ``default`` with share 1 for a drive without stretches (a drive without a style mix) or outside them all."""
    shares = style_shares(s_range, stretches)
    if not shares:
        return default, 1.0
    style = max(shares, key=lambda k: shares[k])  # dicts keep stretch order: the earlier one wins a tie
    return style, shares[style]


def load_held_out(root: str | Path, blocks: str | Path, split: str, scans: ScanDraw | None = None,
                  progress: bool = False) -> tuple[list[HeldOutBlock], list[str]]:
    """The blocks of the split's drives found in ``root`` and ``blocks``, and the split's drives not found
    (no entry in the root's ``gdm_world.yaml``, no poses or no block maps).

    ``scans``: also give every block the map of the drive's own scans along it (``Sequence.scan_points``), which
    reads every scan of the drive once.

    Raises:
        DataFormatError: a pose, world, block or scan file is malformed.
    """
    out: list[HeldOutBlock] = []
    missing: list[str] = []
    for seq in SPLITS[split]:
        recipe = RECIPES[seq]
        name = drive_name(recipe.drive)
        folder = Path(blocks) / name
        files = list_blocks(folder) if folder.is_dir() else []
        if not files or not (Path(root) / 'data_poses' / name / 'poses.txt').is_file():
            missing.append(seq)
            continue
        drive = Kitti360Drive(root, recipe.drive)
        entry = (drive.world.get('drives') or {}).get(name) or {}
        if entry.get('sequence') != seq:
            missing.append(seq)
            continue
        profile = str((entry.get('sensor') or {}).get('profile', recipe.profile))
        stretches = entry.get('stretches') or []
        positions = drive.poses.positions
        s = arc_length(positions)
        radius = block_radius(folder)
        loaded = [load_block(f) for f in files]
        ranges = [(float(b.s_range[0]), float(b.s_range[1])) if b.s_range is not None else
                  (float(k * 150.0), float((k + 1) * 150.0)) for k, b in enumerate(loaded)]
        scan_maps = None if scans is None else \
            stretch_maps(drive, drive.poses.frames, drive.poses.poses, ranges, scans, progress)
        for k, (block, (s0, s1)) in enumerate(zip(loaded, ranges)):
            points = block.points_world()
            # the drive's path past both ends, so that the map there is made as inside the drive: the ground
            # truth reaches ``radius`` past the block's ends, which the block's own stations alone never map
            keep = (s >= s0 - radius - 1e-9) & (s <= s1 + radius + 1e-9)
            style, share = attribute_block((s0, s1), stretches, recipe.style_names()[0])
            sequence = Sequence(name=f'{seq} b{k:03d}', drive=name, positions=positions[keep],
                                ground_offset=drive.ground_offset, gt=points, block_points=[points],
                                radius=radius, scored_path=block.path,
                                scan_points=None if scan_maps is None else [scan_maps[k]])
            out.append(HeldOutBlock(split, sequence, seq, profile, style, share, (s0, s1)))
    return out, missing


def run_blocks(blocks: list[HeldOutBlock], methods: Iterable[str], seeds: list[int], mode1_seed: int,
               run_one: Callable[[Sequence, str, int, int, str], dict[str, Any]],
               truth: Callable[[Sequence], dict[str, Any]]) -> list[dict[str, Any]]:
    """Every (block, method, mode, draw) result, tagged with the block's split, style, profile and draw.

    ``run_one(sequence, method, mode, seed, cache_tag)`` runs (or reads from the cache) one run; ``cache_tag`` is
    a folder name per mode and draw so that the draws of one block do not share a cache file. ``truth(sequence)``
    is the ground truth's own row. Mode 1 runs once (its map does not depend on the sparse draw), with
    ``mode1_seed``.
    """
    rows = []
    for b in blocks:
        tags = {'split': b.split, 'style': b.style, 'profile': b.profile, 'share': b.share,
                'drive_sequence': b.drive_sequence, 'block_km': b.length_km}
        rows.append({**truth(b.sequence), **tags, 'seed': None})
        for mode in HELD_OUT_MODES:
            for seed in (seeds if mode == 3 else [mode1_seed]):
                tag = f'mode3_seed{seed}' if mode == 3 else 'mode1'
                for method in methods:
                    rows.append({**run_one(b.sequence, method, mode, seed, tag), **tags, 'seed': seed})
    return rows


def _mean(values: list) -> float | None:
    vals = [float(v) for v in values if v is not None and v == v]
    return float(np.mean(vals)) if vals else None


_METRICS = ('cd', 'iou_6', 'iou_4', 'iou_2', 's_per_km', 'swept_volume', 'road_share', 'above_3m', 'height_w1',
            *(f'height_band_{k}' for k in range(BANDS)), 'lateral_w1', 'towers_share', 'isolated_share')


def group_table(rows: list[dict[str, Any]], group_key: str) -> list[dict[str, Any]]:
    """One entry per (group, mode, method): ``draws``, per metric the list of per-draw means over the group's
    blocks, ``ratio`` (per draw: mean Mode 3 CD over the method's mean Mode 1 CD in the group), ``blocks``,
    ``straddling`` and ``km``. Groups sorted by name, then the ground truth, Mode 1, Mode 3, methods in
    :data:`~gdm_ros.evaluation.report.METHOD_LABELS` order."""
    order = {m: i for i, m in enumerate(METHOD_LABELS)}
    keys = sorted({(r[group_key], r.get('mode'), r['method']) for r in rows},
                  key=lambda k: (k[0], -1 if k[1] is None else k[1], order.get(k[2], 99)))
    out = []
    for group, mode, method in keys:
        mine = [r for r in rows if (r[group_key], r.get('mode'), r['method']) == (group, mode, method)]
        seeds = sorted({r['seed'] for r in mine}, key=lambda v: -1 if v is None else v)
        per_draw = [[r for r in mine if r['seed'] == seed] for seed in seeds]
        first = per_draw[0]
        entry: dict[str, Any] = {'group': group, 'mode': mode, 'method': method, 'draws': len(seeds),
                                 'blocks': len(first), 'straddling': sum(r['share'] < STRADDLE_SHARE for r in first),
                                 'km': sum(r['block_km'] for r in first)}
        for m in _METRICS:
            entry[m] = [_mean([r.get(m) for r in draw]) for draw in per_draw]
        entry['ratio'] = None
        if mode == 3:
            mode1 = [r for r in rows if (r[group_key], r.get('mode'), r['method']) == (group, 1, method)]
            cd1 = _mean([r.get('cd') for r in mode1])
            entry['ratio'] = [None if cd1 in (None, 0.0) or cd is None else cd / cd1 for cd in entry['cd']]
        out.append(entry)
    return out


def spread(values: list[float | None] | None, scale: float = 1.0, digits: int = 2) -> str:
    """Mean of the draws, and (lowest-highest) beside it where there are several that differ; 'n/a' without a
    value; '-' for no figure at all."""
    if values is None:
        return '-'
    vals = [scale * v for v in values if v is not None and v == v]
    if not vals:
        return 'n/a'
    mean = f'{np.mean(vals):.{digits}f}'
    lo, hi = f'{min(vals):.{digits}f}', f'{max(vals):.{digits}f}'
    return mean if len(vals) == 1 or lo == hi else f'{mean} ({lo}-{hi})'


def _bands(entry: dict[str, Any]) -> str:
    means, widths = [], []
    for k in range(BANDS):
        vals = [100 * v for v in entry[f'height_band_{k}'] if v is not None]
        if not vals:
            return 'n/a'
        means.append(f'{np.mean(vals):.0f}')
        widths.append(0.5 * (max(vals) - min(vals)))
    half = max(widths)
    return ' / '.join(means) + (f' (+-{half:.0f})' if len(entry['height_band_0']) > 1 and half >= 0.5 else '')


TABLE_HEADER = ('| {group} | km (blocks, straddling) | Mode | Method | CD avg. [m] | IoU 6 m [%] | IoU 4 m [%] '
                '| IoU 2 m [%] | s/km | swept volume [%] | road at path [%] | > 3 m [%] | height W1 [m] '
                '| height bands [%] | lateral W1 [m] | towers [%] | isolated [%] | CD Mode 3 / Mode 1 |')
COLUMNS = TABLE_HEADER.count('|') - 1


def held_out_table(rows: list[dict[str, Any]], group_key: str, title: str) -> str:
    """The markdown table of :func:`group_table`: ``title`` names the group column ('Style', 'Profile')."""
    lines = [TABLE_HEADER.format(group=title), '|' + '---|' * COLUMNS]
    seen = set()
    for e in group_table(rows, group_key):
        new = e['group'] not in seen
        seen.add(e['group'])
        head = f"{e['group']} | {e['km']:.2f} km ({e['blocks']}, {e['straddling']})" if new else ' | '
        mode = '-' if e['mode'] is None else e['mode']
        label = METHOD_LABELS.get(e['method'], e['method'])
        if e['method'] == 'ground_truth':
            cd = i6 = i4 = i2 = spk = 'n/a'
        else:
            cd, spk = spread(e['cd']), spread(e['s_per_km'])
            i6, i4, i2 = (spread(e[k], 100, 1) for k in ('iou_6', 'iou_4', 'iou_2'))
        lines.append(f"| {head} | {mode} | {label} | {cd} | {i6} | {i4} | {i2} | {spk} | "
                     f"{spread(e['swept_volume'], 100)} | {spread(e['road_share'], 100, 1)} | "
                     f"{spread(e['above_3m'], 100, 1)} | {spread(e['height_w1'])} | {_bands(e)} | "
                     f"{spread(e['lateral_w1'])} | {spread(e['towers_share'], 100)} | "
                     f"{spread(e['isolated_share'], 100)} | {spread(e['ratio'])} |")
    return '\n'.join(lines)


def picture_blocks(blocks: list[HeldOutBlock]) -> dict[str, HeldOutBlock]:
    """One block per style for its picture: the first of the blocks that lie most fully in that style."""
    best: dict[str, HeldOutBlock] = {}
    for b in blocks:
        if b.style not in best or b.share > best[b.style].share + 1e-9:
            best[b.style] = b
    return best


def legend(seeds: list[int], per_block: int) -> str:
    """How to read the held-out tables."""
    return (f'Every figure is the mean over the group\'s 150 m blocks, each block scored as a sequence of its own '
            f'(its ground-truth block map, the poses inside it, {per_block} sparse returns drawn from it). Mode 3 '
            f'ran with {len(seeds)} sparse draws (seeds {", ".join(map(str, seeds))}): its figures are the mean '
            'over the draws and, in brackets, the lowest and the highest draw; Mode 1 and the ground truth have '
            'one. *height bands*: the mean per band and, in brackets, the largest half-range over the draws. *CD '
            'Mode 3 / Mode 1*: per draw, the mean Mode 3 CD over the same method\'s mean Mode 1 CD of the group. '
            'A block is attributed to the style of the stretch holding the larger share of its length; '
            f'*straddling*: blocks with less than {100 * STRADDLE_SHARE:g} % in their style (counted, not left '
            'out). Profile rows: every block of the drives the profile saw. The columns are those of Table I.')
