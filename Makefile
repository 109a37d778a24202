# The README's two commands: `make demo` and `make test`. Each sets itself up on a fresh machine.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.gdm-installed
PYTEST_ARGS ?=

DATA ?= data
.PHONY: setup lint demo test test-fast data train distill benchmark benchmark-quick demo-bag clean-venv

$(STAMP): requirements.txt setup.py setup.cfg package.xml scripts/imagine_node
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --disable-pip-version-check -q -r requirements.txt
	$(PY) -m pip install --disable-pip-version-check -q --no-deps --no-build-isolation -e .
	@# setup.cfg sends console scripts to lib/gdm_ros (where `ros2 run` looks); link them onto the venv's PATH too.
	@# imagine_node gets the fast launcher (scripts/imagine_node: signals held from its first line), run by this venv.
	@{ echo '#!$(abspath $(PY)) -S'; tail -n +2 scripts/imagine_node; } > $(VENV)/lib/gdm_ros/imagine_node
	@chmod +x $(VENV)/lib/gdm_ros/imagine_node
	@for f in $(VENV)/lib/gdm_ros/*; do ln -sf "../lib/gdm_ros/$$(basename $$f)" $(VENV)/bin/; done
	@touch $(STAMP)

# `ros2 run gdm_ros <exe>` / `ros2 pkg` with AMENT_PREFIX_PATH=$(VENV) look for the ament index marker and
# share/gdm_ros in that prefix, and run lib/gdm_ros/<exe>. An editable install writes no marker and no share
# folder, so make them here (links into the checkout, like the editable install itself). `ros2 launch gdm_ros X`
# finds X by os.walk of share/gdm_ros, which does not enter linked folders: launch/ and rviz/ are real folders of
# links to each file.
INDEX := $(VENV)/share/ament_index/resource_index/packages/gdm_ros
$(INDEX): resource/gdm_ros $(STAMP) $(wildcard launch/*.launch.py rviz/*.rviz)
	@mkdir -p $(dir $(INDEX)) $(VENV)/share/gdm_ros
	rm -rf $(VENV)/share/gdm_ros/package.xml $(VENV)/share/gdm_ros/config
	rm -rf $(VENV)/share/gdm_ros/launch $(VENV)/share/gdm_ros/rviz
	ln -s $(CURDIR)/package.xml $(VENV)/share/gdm_ros/package.xml
	ln -s $(CURDIR)/config $(VENV)/share/gdm_ros/config
	mkdir -p $(VENV)/share/gdm_ros/launch $(VENV)/share/gdm_ros/rviz
	for f in launch/*.launch.py rviz/*.rviz; do ln -s $(CURDIR)/$$f $(VENV)/share/gdm_ros/$$f; done
	cp resource/gdm_ros $(INDEX)

setup: $(STAMP) $(INDEX)

demo: setup
	$(VENV)/bin/gdm_demo

lint: setup  ## the lint and type gate (ruff.toml, setup.cfg [mypy])
	$(VENV)/bin/ruff check gdm_ros test benchmarks launch scripts/imagine_node
	$(VENV)/bin/mypy

test: setup lint  ## the lint and type gate, then the whole pytest suite
	$(PY) -m pytest -q $(PYTEST_ARGS) test

test-fast: setup  ## the quick tier while editing: no lint, no test marked slow or multiprocess (setup.cfg)
	$(PY) -m pytest -q -m "not slow and not multiprocess" $(PYTEST_ARGS) test

# --- the longer jobs (not part of demo/test): data -> train -> benchmark ---
data: setup  ## synthetic KITTI-360-layout root (every split: gdm_synth --help) and its block maps, per drive
	$(VENV)/bin/gdm_synth $(DATA)/kitti360_synth --all
	$(VENV)/bin/gdm_blocks $(DATA)/kitti360_synth --out $(DATA)/blocks

# Every drive of the training split (datasets/synth/world.py SPLITS['train']: the classic street and the styled
# drives); expanded only when train runs.
TRAIN_BLOCKS = $(shell $(PY) -c "from gdm_ros.datasets.synth.world import RECIPES, SPLITS; \
	from gdm_ros.datasets.kitti360 import drive_name; \
	print(' '.join('$(DATA)/blocks/' + drive_name(RECIPES[s].drive) for s in SPLITS['train']))")
TRAIN_OUT ?= gdm_ros/resources/gdm_default.pt

train: setup  ## reproduce the shipped checkpoint from the training split's blocks (needs `make data`; one thread: bitwise)
	OMP_WAIT_POLICY=PASSIVE $(VENV)/bin/gdm_train --blocks $(TRAIN_BLOCKS) --config config/train.yaml \
		--scans $(DATA)/kitti360_synth --out $(TRAIN_OUT) --threads 1

distill: setup  ## the few-step students of the shipped checkpoint, beside it (needs `make data`; one thread: bitwise)
	OMP_WAIT_POLICY=PASSIVE $(VENV)/bin/gdm_distill --checkpoint $(TRAIN_OUT) --blocks $(TRAIN_BLOCKS) \
		--scans $(DATA)/kitti360_synth --config config/train.yaml --threads 1

# The real KITTI odometry paths of the benchmark's last section: optional, skipped when the folder is absent.
REAL ?= ../shared/data/real
benchmark: setup  ## benchmarks/RESULTS.md and its pictures (needs `make data`); the component pages stay as they are
	$(VENV)/bin/gdm_benchmark --out benchmarks --root $(DATA)/kitti360_synth --blocks $(DATA)/blocks \
		--real-dir $(REAL) --methods gdm centroids extrusion

benchmark-quick: setup
	$(VENV)/bin/gdm_benchmark --quick

demo-bag: setup  ## regenerate bags/demo (bag + compact ground truth)
	$(PY) -m gdm_ros.ros.bags.demo_bag

clean-venv:
	rm -rf $(VENV)
