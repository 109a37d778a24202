import os, sys, dataclasses, json
os.environ.setdefault('OMP_WAIT_POLICY','PASSIVE')
import torch; torch.set_num_threads(2)
from pathlib import Path
from gdm_ros.evaluation import runs
from gdm_ros.evaluation.sequences import TEST_SEQUENCES, load_sequence
from gdm_ros.checkpoints import load_checkpoint, default_checkpoint_path
paper = load_checkpoint(None)
cfg = paper.config.replace(imagine=dataclasses.replace(paper.config.imagine, seed=0))
digest = runs.file_digest(default_checkpoint_path())
out = {}
for name in ('I', 'II', 'III'):
    seq = load_sequence(name, 'data/kitti360_synth', 'data/blocks', TEST_SEQUENCES[name])
    for mode in (1, 2, 3):
        spec = runs.RunSpec(seq, 'gdm', mode, cfg, 50, 0)
        fp = runs.fingerprint(spec, digest)
        f = Path('benchmarks/cache') / name / f'gdm_mode{mode}.json'
        lead = json.loads(f.read_text()) if f.is_file() else None
        if lead and lead['fingerprint'] == fp:
            r = lead; src = 'lead cache'
        else:
            r = runs.run(spec, paper.model, digest, Path('/work/data/l_cache_paper')); src = 'rerun (l_cache_paper)'
        out[f'{name}/{mode}'] = r
        print(name, mode, src, round(r['cd'], 3), round(r['iou_2'], 3), round(r['s_per_km'], 2), flush=True)
Path('benchmarks/learned/paper_rows.json').write_text(json.dumps(out, indent=1))
