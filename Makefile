# Every target creates .venv and installs the toolkit on first use.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
OUT ?= out

.PHONY: install demo test bench bench-rl paper lint clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	# exactly this pin: the CPU build on local disk (any other request pulls CUDA)
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -e ".[dev,dask,rl]"
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/gdbn demo --out $(OUT)/demo

test: $(STAMP)
	$(BIN)/python -m pytest -q -p no:cacheprovider

bench: $(STAMP)
	# LKH-3 (elkai) is optional: without it the 50-region tour gap is reported as unavailable
	$(BIN)/python -m pip install -q "elkai>=2.0" || echo "elkai not installable: no LKH-3 gap"
	$(BIN)/python -m benchmarks.run --out $(OUT)/bench

# the paper's evaluation alone (Figs. 3-6): train on 1000 missions, gdbn evaluate --suite paper
paper: $(STAMP)
	$(BIN)/python -m benchmarks.bench_evaluate

lint: $(STAMP)
	$(BIN)/ruff check gdbn models inference datasets tests benchmarks examples

clean:
	rm -rf $(VENV) $(OUT) build dist *.egg-info

# the deep-RL baselines at their stated budget (minutes per algorithm; not in make bench)
bench-rl: $(STAMP)
	$(BIN)/python -m benchmarks.bench_rl --out $(OUT)/bench_rl
