# Two set-up commands (README): `make run` (the main job) and `make test` (the test suite);
# `make docs` builds the documentation site. All create .venv with plain venv + pip from the
# package registries.
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: run test test-rounding test-min docs install-run install-test install-docs clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

install-run: $(BIN)/python
	$(BIN)/python -m pip install -q -e ".[plot]"

install-test: $(BIN)/python
	$(BIN)/python -m pip install -q -e ".[test,plot,gymnax]"

install-docs: $(BIN)/python
	$(BIN)/python -m pip install -q -e ".[docs]"

run: install-run
	$(BIN)/rbmtransfer run ip-cp --out runs/ip_cp --compare experiments/results/ip_cp/ip_cp.json

# PYTEST_ARGS: more pytest options, e.g. PYTEST_ARGS="--test-order reversed".
test: install-test
	$(BIN)/python -m pytest -n 2 --dist loadgroup rbmtransfer tests --junitxml=$(VENV)/junit.xml $(PYTEST_ARGS)

# The numeric tests again with other float32 rounding, so that a tolerance that holds on one
# CPU only fails here too (tests/tolerance.py). XLA:CPU's fast math, with NaNs and infinities
# still honoured, reassociates sums and approximates exp/log/tanh: measured on jaxlib 0.10.2,
# it moved a float32 matmul-sigmoid-mean from 94.78074646 to 94.78059387 (6th digit), where
# --xla_cpu_max_isa=SSE4_2 or AVX2 moved nothing. The compile cache keys on XLA's flags, so
# these programs never mix with the plain run's.
ROUNDING_FLAGS := --xla_cpu_enable_fast_math=true --xla_cpu_fast_math_honor_nans=true \
	--xla_cpu_fast_math_honor_infs=true
ROUNDING_TESTS := tests/test_tolerance.py tests/align tests/rbm tests/rl tests/baselines \
	tests/tasks/test_tasks.py tests/tasks/test_registry.py tests/tasks/test_triplets.py \
	tests/tasks/test_transformed.py tests/tasks/test_sampling.py tests/tasks/test_gym_interop.py \
	tests/tasks/test_gymnax_interop.py tests/test_linalg.py tests/test_sweep_grid.py \
	tests/test_transfer.py tests/guard/test_guard.py tests/test_metrics.py tests/test_compare.py
test-rounding: install-test
	XLA_FLAGS="$(ROUNDING_FLAGS) $$XLA_FLAGS" $(BIN)/python -m pytest -n 2 --dist loadgroup \
		$(ROUNDING_TESTS) $(PYTEST_ARGS)

# The documentation site, into site/ (docs/hooks.py generates its results, performance and
# CLI pages at build time). --strict: any warning, a broken link or reference among them,
# fails the build.
docs: install-docs
	NO_MKDOCS_2_WARNING=1 $(BIN)/python -m mkdocs build --strict

# The declared lower bounds of pyproject.toml, installed exactly in a fresh venv, with the
# test tools at their own lower bounds. Keep in step with pyproject.toml.
MIN_VENV ?= .venv-min
MIN_DEPS := jax==0.8.0 jaxlib==0.8.0 optax==0.2.3 chex==0.1.87 gymnasium==1.0.0 \
	numpy==2.2.0 tqdm==4.66.0 flatbuffers==24.3.25
MIN_TEST_DEPS := pytest==8.0.0 pytest-xdist==3.5.0 hypothesis==6.100.0 matplotlib==3.8.4

# The fast tests on the floors: everything but the two end-to-end experiment smoke runs
# (tests/jobs/test_transfer_pipeline.py, tests/jobs/test_robustness.py), which only add compile time.
test-min:
	rm -rf $(MIN_VENV)
	$(PYTHON) -m venv $(MIN_VENV)
	$(MIN_VENV)/bin/python -m pip install -q --upgrade pip
	$(MIN_VENV)/bin/python -m pip install -q $(MIN_DEPS) $(MIN_TEST_DEPS)
	$(MIN_VENV)/bin/python -m pip install -q --no-deps -e .
	$(MIN_VENV)/bin/python -m pip check
	$(MIN_VENV)/bin/python -m pytest -n 2 --dist loadgroup rbmtransfer tests -p no:cacheprovider \
		--ignore=tests/jobs/test_transfer_pipeline.py --ignore=tests/jobs/test_robustness.py

clean:
	rm -rf $(VENV) $(MIN_VENV) *.egg-info site
