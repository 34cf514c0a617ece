# Every target creates its own virtual environment (.venv) and installs the package into it.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# Persistent XLA compilation cache: later runs of tests, demos and benchmarks skip most compiles.
export JAX_COMPILATION_CACHE_DIR ?= $(CURDIR)/.jax_cache
export JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS ?= 1
export MPLBACKEND ?= Agg

.PHONY: help venv demo test test-slow bench bench-bo lint study-random study-random-small \
        study-hexa study-hexa-small render clean

help:
	@echo "make demo                short episode batch: default vs expert gains, writes results/demo/*.png"
	@echo "make test                fast test suite (CPU)"
	@echo "make test-slow           slow tests (reference-horizon physics, long studies)"
	@echo "make bench               rollout throughput benchmark -> results/bench/"
	@echo "make bench-bo            gp_jax vs BoTorch vs bayes_opt -> results/bench_bo/"
	@echo "make study-random(-small) random-function study (thesis ch. 3)"
	@echo "make study-hexa(-small)   hexarotor gain-learning study (thesis ch. 4)"
	@echo "make lint                ruff"

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test,progress]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(PY) -m mjx_hexa.demo

test: $(STAMP)
	$(PY) -m pytest -q

test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow

bench: $(STAMP)
	$(PY) benchmarks/bench_rollout.py

$(VENV)/.bench-bo: $(STAMP)
	$(PY) -m pip install -q -e '.[bench-bo]'
	touch $@

bench-bo: $(VENV)/.bench-bo
	$(PY) benchmarks/bench_bo.py

lint: $(STAMP)
	$(PY) -m pip install -q 'ruff>=0.6'
	$(VENV)/bin/ruff check mjx_hexa gp_jax experiments benchmarks tests

study-random: $(STAMP)
	$(PY) -m experiments.random_functions.run --config experiments/random_functions/full.toml
	$(PY) -m experiments.random_functions.plot --results results/random_functions/full

study-random-small: $(STAMP)
	$(PY) -m experiments.random_functions.run --config experiments/random_functions/small.toml
	$(PY) -m experiments.random_functions.plot --results results/random_functions/small

study-hexa: $(STAMP)
	$(PY) -m experiments.hexarotor.run --config experiments/hexarotor/full.toml
	$(PY) -m experiments.hexarotor.plot --results results/hexarotor/full

study-hexa-small: $(STAMP)
	$(PY) -m experiments.hexarotor.run --config experiments/hexarotor/small.toml
	$(PY) -m experiments.hexarotor.plot --results results/hexarotor/small

clean:
	rm -rf $(VENV) .jax_cache results .pytest_cache
