"""One benchmark run = (sequence, method, mode): generate, score, time, and cache the result.

Methods, all on the same inputs (path, ground offset, Mode 3 sparse returns):

- ``gdm``: stage 1 + the denoiser with the configured sampler (the product; the sampler comparison,
  :mod:`gdm_ros.evaluation.samplers`, sets others).
- ``centroids``: the stage-1 centroids alone (no model).
- ``extrusion``: a corridor extrusion, ground band at road height out to w plus walls at +-w.

Each run is scored by the paper's Table I metrics and by the plausibility metrics (:func:`gdm_ros.metrics.
plausibility`: swept volume, road share at the path, height profile, layout) with the vehicle of the config's
``vehicle`` section; :func:`ground_truth_row` scores the ground truth itself the same way. A result is cached as
JSON next to a compact copy of the generated map, under a fingerprint of everything that determines it (config
sections, checkpoint bytes, sparse draw, ground truth, the scores computed), so rerunning one row is cheap and a
changed model or config never reuses a stale number. A cached run that differs only in the scores computed
(an older :data:`SCORES_VERSION`) is scored again from its cached map, not generated again.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, Iterator

import numpy as np

from gdm_ros.evaluation.baselines import extrude
from gdm_ros.evaluation.sequences import Sequence
from gdm_ros.config import GdmConfig
from gdm_ros.pipeline.results import ImaginedMap
from gdm_ros.pipeline.imagine import imagine
from gdm_ros.metrics import evaluate, plausibility
from gdm_ros.provenance import file_sha256

#: Bumped when a run's stored scores change (a cached result without them is scored again from its cached map):
#: 3 = the layout metrics (lateral W1, towers share, isolated share).
SCORES_VERSION = 3
#: Bumped when the generation code makes other maps from the same inputs and settings (the fingerprint holds the
#: settings, not the code): 2 = the driven volume measured against every pass of the drive; 3 = every cell holding a
#: sparse return has room for it (stage2/denoising.py); 4 = Mode 3's ground level from the returns, and a chunk's
#: margin as long as the stations its cells hear (pipeline/chunks.py); 5 = the returns' heights measured from the
#: path's own road at every station (stage1/grouping.py station_road_heights).
GENERATION_VERSION = 5


@dataclass(frozen=True)
class RunSpec:
    """What to run: the sequence, the method, the mode, and the knobs shared by all runs."""

    sequence: Sequence
    method: str
    mode: int
    config: GdmConfig
    sparse_per_block: int = 50
    sparse_seed: int = 0
    sparse_source: str = 'map'


def run_config(spec: RunSpec) -> GdmConfig:
    """The configuration one run uses: the base config with this run's mode and ground offset."""
    cfg = spec.config
    corridor = dataclasses.replace(cfg.corridor, mode=spec.mode, ground_offset=spec.sequence.ground_offset)
    return cfg.replace(corridor=corridor)


def fingerprint(spec: RunSpec, checkpoint_digest: str, scores_version: int | None = None) -> str:
    """A digest of everything that determines a run's result (``scores_version``: that of the scores computed,
    :data:`SCORES_VERSION` by default; an older one gives the fingerprint a run cached by that version carries)."""
    cfg = run_config(spec)
    seq = spec.sequence
    scores = SCORES_VERSION if scores_version is None else scores_version
    payload = {
        'sequence': seq.name, 'drive': seq.drive, 'method': spec.method, 'mode': spec.mode,
        'corridor': dataclasses.asdict(cfg.corridor), 'imagine': dataclasses.asdict(cfg.imagine),
        'diffusion': ({**dataclasses.asdict(cfg.schedule), **dataclasses.asdict(cfg.sampling),
                       'vehicle': dataclasses.asdict(cfg.vehicle)} if spec.method.startswith('gdm') else None),
        'checkpoint': checkpoint_digest if spec.method.startswith('gdm') else None,
        'sparse': _sparse_identity(spec) if spec.mode == 3 else None,
        'gt': _points_digest([seq.gt]), 'path': hashlib.sha256(seq.positions.tobytes()).hexdigest(),
        'scored': None if seq.scored_path is None else [hashlib.sha256(seq.scored_path.tobytes()).hexdigest(),
                                                        seq.radius],
        'scores': [scores, dataclasses.asdict(cfg.vehicle)], 'generation': GENERATION_VERSION,
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=list).encode()).hexdigest()[:16]


def _sparse_identity(spec: RunSpec) -> list:
    """The draw's count and seed, and for a draw from the scans a digest of what it draws from."""
    if spec.sparse_source == 'map':  # the ground truth is in the fingerprint already
        return [spec.sparse_per_block, spec.sparse_seed]
    return [spec.sparse_per_block, spec.sparse_seed, spec.sparse_source,
            _points_digest(spec.sequence.scan_points or [])]


def _points_digest(clouds: list[np.ndarray]) -> str:
    """A sha256 over about 4096 evenly spaced points of each cloud (enough to tell clouds apart, cheap to take)."""
    h = hashlib.sha256()
    for points in clouds:
        h.update(np.ascontiguousarray(points[:: max(1, len(points) // 4096)]).tobytes())
    return h.hexdigest()


def _with_student(spec: RunSpec, model: Any, checkpoint_digest: str) -> str:
    """The checkpoint's digest, and for the distilled sampler that of the student's weights too (the students
    file may be remade beside an unchanged teacher)."""
    sampling = run_config(spec).sampling
    if not spec.method.startswith('gdm') or sampling.sampler != 'distilled':
        return checkpoint_digest
    from gdm_ros.stage2.denoiser import network_for
    network = getattr(network_for(model, sampling), 'network')  # a student is a TrainedDenoiser
    h = hashlib.sha256()
    for name, tensor in sorted(network.state_dict().items()):
        h.update(name.encode())
        h.update(tensor.detach().cpu().numpy().tobytes())
    return f'{checkpoint_digest}+{h.hexdigest()[:16]}'


def generate(spec: RunSpec, model: Any) -> ImaginedMap:
    """Generate the map of one run (no caching, no scoring)."""
    cfg = run_config(spec)
    seq = spec.sequence
    sparse = seq.sparse(spec.sparse_per_block, spec.sparse_seed, spec.sparse_source) if spec.mode == 3 else None
    if spec.method == 'extrusion':
        return extrude(seq.positions, sparse, cfg)
    return imagine(seq.positions, sparse, cfg, model if spec.method.startswith('gdm') else None)


def cache_paths(cache: Path, spec: RunSpec) -> tuple[Path, Path]:
    """The JSON result and the compact map of a run in the cache folder."""
    stem = cache / spec.sequence.name / f'{spec.method}_mode{spec.mode}'
    return stem.with_suffix('.json'), stem.with_suffix('.npz')


def run(spec: RunSpec, model: Any, checkpoint_digest: str, cache: Path | None) -> dict[str, Any]:
    """Run, score and cache one (sequence, method, mode); a cached result with the same fingerprint is reused,
    and one that differs only in its scores version is scored again from its cached map (:func:`rescore`).

    Returns:
        The result: metrics (``cd``, ``iou_6``, ``iou_4``, ``iou_2`` and the keys of
        :meth:`gdm_ros.metrics.Plausibility.as_dict`), ``seconds`` (completion time of the whole generation),
        ``s_per_km``, ``points``, ``length_km`` and the run's identity. Scores, points and the cached map are
        those of the sequence's scored region (:meth:`Sequence.scored`); the time is that of the whole path.

    Raises:
        GdmError: generation or scoring failed (bad inputs, config or model).
    """
    checkpoint_digest = _with_student(spec, model, checkpoint_digest)
    key = fingerprint(spec, checkpoint_digest)
    if cache is not None:
        json_path, map_path = cache_paths(cache, spec)
        if json_path.is_file() and map_path.is_file():
            cached = json.loads(json_path.read_text())
            if cached.get('fingerprint') == key:
                return cached
            older = {fingerprint(spec, checkpoint_digest, v) for v in range(1, SCORES_VERSION)}
            if cached.get('fingerprint') in older:
                result = rescore(cached, spec, load_cached_map(cache, spec), key)
                with _replaced(json_path) as f:
                    f.write(json.dumps(result, indent=1).encode())
                return result
    result_map = generate(spec, model)
    seq = spec.sequence
    scored = seq.scored(result_map.points)
    points, confidence = result_map.points[scored], result_map.confidence[scored]
    metrics = evaluate(seq.gt, points)
    result = {
        'fingerprint': key, 'sequence': seq.name, 'drive': seq.drive, 'method': spec.method, 'mode': spec.mode,
        'length_km': seq.length_km, 'points': int(len(points)), 'seconds': result_map.seconds,
        's_per_km': result_map.seconds / seq.length_km, **metrics,
        **score_plausibility(seq, points, spec.config),
        'sampler': run_config(spec).sampling.sampler if spec.method.startswith('gdm') else None,
        'steps': run_config(spec).sampling.steps if spec.method.startswith('gdm') else None,
    }
    if cache is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        origin = seq.positions[0]
        with _replaced(map_path) as f:
            np.savez_compressed(f, origin=origin, points=(points - origin).astype(np.float32),
                                confidence=confidence, width_left=result_map.width_left,
                                width_right=result_map.width_right)
        with _replaced(json_path) as f:
            f.write(json.dumps(result, indent=1).encode())
    return result


@contextmanager
def _replaced(path: Path) -> Iterator[BinaryIO]:
    """A file written beside ``path`` that replaces it when the block ends: two runs sharing a cache (two variants
    of one validation, each computing the same Mode 1 run) never read a half-written file."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix='.part')
    try:
        with os.fdopen(fd, 'wb') as f:
            yield f
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def rescore(cached: dict[str, Any], spec: RunSpec, points: np.ndarray, key: str) -> dict[str, Any]:
    """A cached result scored again by this version's plausibility metrics from its cached map (``points``), under
    the fingerprint ``key``.

    Everything the run measured stays as it is (generation time, points, CD, IoU and the plausibility scores it
    already had): those were computed on the float64 map, of which the cache keeps a float32 copy, and a float32
    copy moves points that lie exactly on a threshold (the driven-volume rule puts many exactly on the road, at a
    band edge), which would change the road share by half a point. Only the scores the result lacks are computed
    from the copy.

    Raises:
        PointCloudError: the cached map is empty or malformed.
        PathError: the sequence's path is malformed.
    """
    fresh = score_plausibility(spec.sequence, points, spec.config)
    return {**fresh, **cached, 'fingerprint': key}


def score_plausibility(seq: Sequence, points: np.ndarray, config: GdmConfig) -> dict[str, float | None]:
    """The plausibility metrics of a map of ``seq`` (heights compared with the sequence's ground truth)."""
    vehicle = config.vehicle
    return plausibility(points, seq.positions, seq.ground_offset, seq.gt, half_width=vehicle.half_width,
                        height=vehicle.height).as_dict()


def ground_truth_row(seq: Sequence, config: GdmConfig) -> dict[str, Any]:
    """The ground truth scored like a method (its own plausibility values; CD 0 and IoU 1 by definition), for
    the row that every sequence's methods are read against."""
    return {'sequence': seq.name, 'drive': seq.drive, 'method': 'ground_truth', 'mode': None,
            'length_km': seq.length_km, 'points': int(len(seq.gt)), **score_plausibility(seq, seq.gt, config)}


def load_cached_map(cache: Path, spec: RunSpec) -> np.ndarray:
    """World points of a cached run's map (float64)."""
    _, map_path = cache_paths(cache, spec)
    with np.load(map_path) as data:
        return data['points'].astype(np.float64) + data['origin']


def file_digest(path: Path | None) -> str:
    """sha256 of a file (the checkpoint), or 'none'."""
    return 'none' if path is None else file_sha256(path)
