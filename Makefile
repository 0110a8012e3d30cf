# Every target sets up its own virtual environment, so `make demo` and `make test` work on a
# fresh machine. CONSTRAINTS pins torch to the CPU wheel of the project's machines; elsewhere
# run `make test CONSTRAINTS=` to take any torch that pyproject.toml allows.
VENV ?= .venv
CONSTRAINTS ?= constraints.txt
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: venv demo test lint

venv: $(STAMP)

# The corruptions of `dicc robustness` (dicc.evaluation.robustness.corruptions) come from
# imagecorruptions-imaug (Apache-2.0), installed without its declared dependencies: they ask
# for opencv-python, a second cv2 over opencv-python-headless, and what else it needs (numba,
# scikit-image, scipy, pillow) is ours. An extra cannot say that, so it is no extra.
$(STAMP): pyproject.toml constraints.txt
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet $(if $(CONSTRAINTS),-c $(CONSTRAINTS)) -e '.[dev,onnx,engines]'
	$(PY) -m pip install --quiet --no-deps 'imagecorruptions-imaug==1.1.5'
	touch $(STAMP)

# The main job end to end on embedded defaults: fresh random-dot stereograms, the shipped
# DICC checkpoint scored on their test split, and a prediction on the real Middlebury
# Motorcycle pair that scikit-image ships. Everything lands in out/.
demo: $(STAMP)
	$(VENV)/bin/rdsgen --n 40 --seed 7 --out out/demo.h5 --preview out/demo-preview.png --force
	$(VENV)/bin/dicc eval --model dicc-rds --data out/demo.h5 --split test --out out/demo-eval.json
	$(VENV)/bin/dicc predict --data motorcycle --model dicc-rds --out out/motorcycle.png --entropy

# The suite in worker processes (pytest-xdist: one per core, at most 4; the root conftest.py
# shares the cores' torch threads among them), so that it stays inside 15 minutes on 2 cores;
# the 25 slowest tests close its output, the first to move behind `slow` when it does not.
test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/pytest -n auto --maxprocesses 4 --dist loadgroup --durations=25

lint: $(STAMP)
	$(VENV)/bin/ruff check .
