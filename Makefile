# Two commands for a fresh machine:  make demo   and   make test
VENV   ?= .venv
PYTHON ?= python3
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: setup demo test bench bench-quick clean

$(STAMP): setup.py
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test,oiio]'
	touch $(STAMP)

setup: $(STAMP)
	sh scripts/ensure_llvm.sh $(PY)

demo: setup
	$(VENV)/bin/mi-ellipse compare scenes/plane.xml -o out
	@echo "Open out/compare.png (side by side), out/crops.png (horizon), out/errors.png; numbers in out/compare.md"

# A worker per core (two in CI), a test file each at a time (a file's tests share
# their scenes); numpy's small solves single-threaded beside them.
test: setup
	OPENBLAS_NUM_THREADS=1 $(PY) -m pytest -q -n auto --dist loadfile tests

bench-quick: setup
	$(VENV)/bin/mi-ellipse bench --quick --out out/bench

bench: setup
	$(VENV)/bin/mi-ellipse bench --out docs

clean:
	rm -rf $(VENV) out *.egg-info
