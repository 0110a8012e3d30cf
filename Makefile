# Every target sets up its own virtual environment, so `make demo` and `make test` work on a
# fresh machine. CONSTRAINTS pins torch to the CPU wheel of the project's machines; elsewhere
# run `make test CONSTRAINTS=` to take any torch that pyproject.toml allows.
VENV ?= .venv
CONSTRAINTS ?= constraints.txt
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp

.PHONY: venv demo test lint

venv: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet $(if $(CONSTRAINTS),-c $(CONSTRAINTS)) -e '.[dev,onnx,engines]'
	touch $(STAMP)

# The main job end to end on embedded defaults: fresh random-dot stereograms, the shipped
# DICC checkpoint scored on their test split, and a prediction on the real Middlebury
# Motorcycle pair that scikit-image ships. Everything lands in out/.
demo: $(STAMP)
	$(VENV)/bin/rdsgen --n 40 --seed 7 --out out/demo.h5 --preview out/demo-preview.png --force
	$(VENV)/bin/dicc eval --model dicc-rds --data out/demo.h5 --split test --out out/demo-eval.json
	$(VENV)/bin/dicc predict --data motorcycle --model dicc-rds --out out/motorcycle.png --entropy

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/pytest

lint: $(STAMP)
	$(VENV)/bin/ruff check .
