# Set-up, tests and demo. `make test` and `make demo` each do the whole set-up on a
# fresh Debian/Ubuntu machine: system libraries (as root), a virtual environment,
# torch as the CPU build, and this package with its dev extra.

PYTHON ?= python3
VENV ?= .venv
TORCH ?= torch==2.13.0
SYSTEM_PACKAGES = libusb-1.0-0 libgl1 libgomp1 g++
BIN = $(VENV)/bin
# wheels are installed once per machine; a pip cache beside the venv would double its 4.5 GB on disk
export PIP_NO_CACHE_DIR = 1

.PHONY: install system-deps test demo bench ci-report clean

system-deps:
	@if dpkg -s $(SYSTEM_PACKAGES) >/dev/null 2>&1; then \
		true; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
		echo "installing $(SYSTEM_PACKAGES) (open3d's libraries, a C++ compiler for the checker)"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $(SYSTEM_PACKAGES) >/dev/null; \
	else \
		echo "open3d needs system libraries and the checker a C++ compiler; run: sudo apt-get install -y $(SYSTEM_PACKAGES)" >&2; \
	fi

$(BIN)/.installed: pyproject.toml setup.py prune_eval/_fastcheck.cpp
	@$(MAKE) --no-print-directory system-deps
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q "$(TORCH)"
	$(BIN)/pip install -q -e ".[dev]"
	@touch $@

install: $(BIN)/.installed

test: install
	$(BIN)/pytest -q

ci-report: install
	PATH="$(abspath $(BIN)):$$PATH" bash pipelines/ci_report.sh reports/ci

demo: install
	PATH="$(abspath $(BIN)):$$PATH" bash pipelines/demo.sh

bench: install
	$(BIN)/python benchmarks/label_bench.py --quick

clean:
	rm -rf $(VENV) example .pytest_cache
