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
        study-hexa study-hexa-safe study-hexa-small render gl-deps browser-deps report-screenshots lock api-docs clean

help:
	@echo "make demo                short episode batch: default vs expert gains, writes results/demo/*.png"
	@echo "make test                fast test suite (CPU)"
	@echo "make test-slow           slow tests (reference-horizon physics, long studies)"
	@echo "make bench               rollout throughput benchmark -> results/bench/"
	@echo "make bench-bo            gp_jax vs BoTorch vs bayes_opt -> results/bench_bo/"
	@echo "make study-random(-small) random-function study (thesis ch. 3)"
	@echo "make study-hexa(-small)   hexarotor gain-learning study (thesis ch. 4)"
	@echo "make study-hexa-safe      issue 13's safe 4-D and 12-D learners on the reference task (GPU)"
	@echo "make render              frames + GIF of an episode -> results/render/ (MUJOCO_GL=egl|osmesa)"
	@echo "make gl-deps             headless OpenGL libraries for rendering (apt-get, only if missing)"
	@echo "make browser-deps        headless Chromium for the report tests (apt-get, only if missing)"
	@echo "make report-screenshots  docs/figures/report_*.png from the browser test"
	@echo "make lock                refresh constraints.txt (fresh venv, unpinned install, freeze)"
	@echo "make api-docs            regenerate docs/api.md from the docstrings"
	@echo "make lint                ruff"

# constraints.txt pins the exact versions CI ran (`make lock` refreshes it).
$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e '.[test,progress]'
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(PY) -m mjx_hexa.app.demo

# The suite is compile- and trace-bound (single-threaded per process): TEST_WORKERS pytest-xdist
# workers, one test file per worker at a time (--dist loadfile keeps each file's module and session
# fixtures in one process). TEST_WORKERS=0 runs it in this process. Timings: docs/testing.md.
TEST_WORKERS ?= 2
test: $(STAMP) gl-deps browser-deps
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile

test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow

bench: $(STAMP)
	$(PY) benchmarks/bench_rollout.py

$(VENV)/.bench-bo: $(STAMP)
	$(PY) -m pip install -q -c constraints.txt -e '.[bench-bo]'
	touch $@

bench-bo: $(VENV)/.bench-bo
	$(PY) benchmarks/bench_bo.py

lint: $(STAMP)
	$(PY) -m pip install -q 'ruff==0.17.8'  # pinned: newer ruff versions add rules
	$(VENV)/bin/ruff check mjx_hexa gp_jax experiments benchmarks tests tools

study-random: $(STAMP)
	$(PY) -m experiments.random_functions.run --config experiments/random_functions/full.toml
	$(PY) -m experiments.random_functions.plot --results results/random_functions/full
	$(PY) -m experiments.random_functions.findings --results results/random_functions/full > /dev/null

study-random-small: $(STAMP)
	$(PY) -m experiments.random_functions.run --config experiments/random_functions/small.toml
	$(PY) -m experiments.random_functions.plot --results results/random_functions/small
	$(PY) -m experiments.random_functions.findings --results results/random_functions/small > /dev/null

study-hexa: $(STAMP)
	$(PY) -m experiments.hexarotor.run --config experiments/hexarotor/full.toml
	$(PY) -m experiments.hexarotor.plot --results results/hexarotor/full

study-hexa-safe: $(STAMP)
	$(PY) -m experiments.hexarotor.run --config experiments/hexarotor/safe.toml --phases baselines,protocol
	$(PY) -m experiments.hexarotor.plot --results results/hexarotor/safe

study-hexa-small: $(STAMP)
	$(PY) -m experiments.hexarotor.run --config experiments/hexarotor/small.toml --phases baselines,batch,robust,gradient
	$(PY) -m experiments.hexarotor.plot --results results/hexarotor/small

# Headless OpenGL (Mesa's OSMesa and EGL) for `mjx-hexa render` and its test. Installs only what is
# missing and only where apt-get may run (root on Debian/Ubuntu, as on the CI machine); otherwise
# it says so and the render test skips with that reason.
GL_PKGS := libosmesa6 libegl1 libgl1
gl-deps:
	@if ! ldconfig -p 2>/dev/null | grep -q 'libOSMesa\.so' || ! ldconfig -p 2>/dev/null | grep -q 'libEGL\.so\.1'; then \
	  if command -v apt-get >/dev/null 2>&1 && [ "$$(id -u)" = 0 ]; then \
	    export DEBIAN_FRONTEND=noninteractive; \
	    (apt-get install -y -qq $(GL_PKGS) >/dev/null 2>&1 || \
	     (apt-get update -qq >/dev/null 2>&1 && apt-get install -y -qq $(GL_PKGS) >/dev/null 2>&1)) \
	    || echo "gl-deps: could not install $(GL_PKGS); rendering tests will skip"; \
	  else echo "gl-deps: $(GL_PKGS) missing and apt-get unavailable (not root?); rendering tests will skip"; fi; \
	fi

# Headless Chromium (Debian's `chromium`) for the report's browser tests, installed only when
# missing and only where apt-get may run; otherwise those tests skip and say why.
browser-deps:
	@if ! command -v chromium >/dev/null 2>&1 && ! command -v chromium-browser >/dev/null 2>&1; then \
	  if command -v apt-get >/dev/null 2>&1 && [ "$$(id -u)" = 0 ]; then \
	    export DEBIAN_FRONTEND=noninteractive; \
	    (apt-get install -y -qq chromium >/dev/null 2>&1 || \
	     (apt-get update -qq >/dev/null 2>&1 && apt-get install -y -qq chromium >/dev/null 2>&1)) \
	    || echo "browser-deps: could not install chromium; the browser tests will skip"; \
	  else echo "browser-deps: chromium missing and apt-get unavailable (not root?); the browser tests will skip"; fi; \
	fi

report-screenshots: $(STAMP) browser-deps
	MJX_HEXA_DOCS_SCREENSHOTS=docs/figures $(PY) -m pytest -q tests/app/test_browser.py -k renders

# A fresh venv with the package installed unpinned, then its exact versions -> constraints.txt.
LOCK_VENV := .lock-venv
lock:
	rm -rf $(LOCK_VENV)
	$(PYTHON) -m venv $(LOCK_VENV)
	$(LOCK_VENV)/bin/python -m pip install -q --upgrade pip
	$(LOCK_VENV)/bin/python -m pip install -q '.[test,progress]'
	$(LOCK_VENV)/bin/python tools/lock_constraints.py --extras test,progress --out constraints.txt
	rm -rf $(LOCK_VENV)

render: $(STAMP) gl-deps
	MUJOCO_GL=$${MUJOCO_GL:-egl} $(VENV)/bin/mjx-hexa render --config mjx_hexa/configs/render_fast.toml

api-docs: $(STAMP)
	$(PY) docs/gen_api.py > docs/api.md

clean:
	rm -rf $(VENV) .jax_cache results .pytest_cache
