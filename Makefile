# The README's two commands. Both create .venv when it is missing and install the package into it.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
# torch is installed first, pinned to the release we develop and test with, so pip does not
# resolve the open range in pyproject.toml to a multi-GB download of a different build.
TORCH_SPEC ?= torch==2.14.1 torchvision==0.29.1

.PHONY: demo test test-threads lint format install clean bench repro

$(VENV)/.installed: pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet $(TORCH_SPEC)
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $@

install: $(VENV)/.installed

demo: install
	$(VENV)/bin/uni6d demo --out outputs/demo

# one worker per core (pytest-xdist; each test file on one worker, so its module fixtures are built
# once), each with its share of the threads (tests/conftest.py)
test: install
	$(PY) -m pytest -n auto --dist loadfile --durations=15

# the formatter, the import sorter and pyflakes (ruff, configured in pyproject.toml) in check mode;
# CI runs it
LINTED := src tests benchmarks
lint: install
	$(VENV)/bin/ruff format --check $(LINTED)
	$(VENV)/bin/ruff check $(LINTED)

# rewrite the files as lint wants them
format: install
	$(VENV)/bin/ruff check --fix $(LINTED)
	$(VENV)/bin/ruff format $(LINTED)

# the tests marked `training` (their outcome depends on the CPU's kernels and the thread count)
# as each machine of our kind runs them: 1 and 2 threads, with this CPU's kernels and with
# PyTorch's, oneDNN's and MKL's AVX2 kernels (an AVX2-only machine); every combination must pass
test-threads: install
	@set -e; for isa in native avx2; do for t in 1 2; do \
	  echo "== $$t thread(s), $$isa kernels"; \
	  if [ $$isa = avx2 ]; then env="ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2 MKL_ENABLE_INSTRUCTIONS=AVX2"; else env=; fi; \
	  env $$env OMP_NUM_THREADS=$$t MKL_NUM_THREADS=$$t $(PY) -m pytest -m training -p no:cacheprovider; \
	done; done

# the study of docs/results.md from nothing (many CPU hours; resumable: rerun to continue).
# JOBS=2: two workers share it, each with one thread per core they get (locks in outputs/repro/locks)
JOBS ?= 1
repro: install
	@if [ "$(JOBS)" = 1 ]; then $(PY) benchmarks/study/repro.py --out outputs/repro; else \
	  t=$$(( $$(nproc) / $(JOBS) )); [ $$t -ge 1 ] || t=1; \
	  for i in $$(seq $(JOBS)); do $(PY) benchmarks/study/repro.py --out outputs/repro --threads $$t & sleep 5; done; wait; fi

bench: install
	$(PY) benchmarks/speed/preprocess.py --write docs/benchmarks.md

clean:
	rm -rf $(VENV) outputs
