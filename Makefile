# cflab — two commands for a newcomer:  make reproduce   and   make test
# Everything is installed by this file into .venv from environment.txt (PyPI only).

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.cflab-installed
export TF_CPP_MIN_LOG_LEVEL := 2
export TF_ENABLE_ONEDNN_OPTS := 0
export MPLBACKEND := Agg

.PHONY: all venv test reproduce bench clean distclean help

help:
	@echo "make reproduce  - run every notebook on the digital twin, figures + figures/REPORT.md"
	@echo "make test       - unit tests + every notebook in quick mode"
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

test: $(STAMP)
	$(PY) -m pytest

reproduce: $(STAMP)
	$(PY) -m cflab reproduce

bench: $(STAMP)
	$(PY) -m benchmarks

clean:
	rm -rf build figures/*.png figures/*.csv figures/*.json figures/*.md figures/report

distclean: clean
	rm -rf $(VENV) data/*/ data/*.json
