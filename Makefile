# cflab — two commands for a newcomer:  make reproduce   and   make test
# Everything is installed by this file into .venv from environment.txt (PyPI only).

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.cflab-installed
export TF_CPP_MIN_LOG_LEVEL := 2
export TF_ENABLE_ONEDNN_OPTS := 0
export MPLBACKEND := Agg

# Debian packages the firmware tests need (compile the sketch, run it in simavr).
APT_PACKAGES := gcc-avr avr-libc arduino-core-avr arduino-mk libsimavr-dev

.PHONY: all venv firmware-deps lint test reproduce bench clean distclean help

help:
	@echo "make reproduce  - run every notebook on the digital twin, figures + figures/REPORT.md"
	@echo "make test       - ruff + import-linter, unit tests + doctests + every notebook in quick mode"
	@echo "make lint       - ruff (style) and import-linter (architecture layers) only"
	@echo "make bench      - benchmarks (medians, side by side)"
	@echo "make clean      - remove executed notebooks and generated figures/data"

# (Re)create the virtualenv when it is missing or older than environment.txt / pyproject.toml.
$(STAMP): environment.txt pyproject.toml
	rm -rf $(VENV)
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip==26.3
	$(PY) -m pip install --quiet -r environment.txt
	$(PY) -m pip install --quiet --no-deps -e .
	$(PY) -c "import cflab, cv2, tensorflow, sklearn; print('cflab', cflab.__version__, 'env ok')"
	touch $(STAMP)

venv: $(STAMP)

# Installs the firmware toolchain with apt when it is missing and we are root (as in CI);
# otherwise says what to install (the firmware tests then skip, except under CI=true).
firmware-deps:
	@if [ -e /usr/share/arduino/Arduino.mk ] && [ -e /usr/include/simavr/sim_avr.h ] \
	    && command -v avr-gcc >/dev/null; then \
	  echo "firmware tools present"; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	  echo "installing firmware tools: $(APT_PACKAGES)"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(APT_PACKAGES); \
	else \
	  echo "firmware tools missing: run 'sudo apt-get install -y $(APT_PACKAGES)' (firmware tests will skip)"; \
	fi

# The style gate (ruff: lint + import order, line length 100) and the architecture gate
# (import-linter: the layers and forbidden imports in pyproject.toml) run before the tests.
lint: $(STAMP)
	$(VENV)/bin/ruff check cflab tests benchmarks tools
	$(VENV)/bin/lint-imports

test: $(STAMP) firmware-deps lint
	$(PY) -m pytest

reproduce: $(STAMP)
	$(PY) -m cflab reproduce

bench: $(STAMP)
	$(PY) -m benchmarks

clean:
	rm -rf build figures/*.png figures/*.csv figures/*.json figures/*.md figures/report

distclean: clean
	rm -rf $(VENV) data/*/ data/*.json
