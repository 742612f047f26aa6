# The whole set-up on a fresh machine: `make run` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
OUT ?= out/default

.PHONY: install run test lint bench clean system-deps

# Off-screen rendering needs EGL and Mesa. Installed here when missing and we may (root + apt);
# otherwise one line says which Debian packages to install.
system-deps:
	@if ! ldconfig -p | grep -q 'libEGL.so.1' || ! ls /usr/lib/*/dri/swrast_dri.so >/dev/null 2>&1; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libegl1 libgl1-mesa-dri; \
	  else \
	    echo "off-screen rendering needs the Debian packages libegl1 libgl1-mesa-dri: sudo apt-get install libegl1 libgl1-mesa-dri"; \
	  fi; \
	fi

$(STAMP): pyproject.toml
	@$(MAKE) --no-print-directory system-deps
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

# The main job: a default rose harvest episode (result.json, overlays) in $(OUT).
run: $(STAMP)
	$(BIN)/harvest run --out $(OUT)

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy

test: lint
	$(BIN)/pytest -q

bench: $(STAMP)
	$(BIN)/python scripts/bench_scene.py
	$(BIN)/python scripts/bench_robot.py
	$(BIN)/python scripts/bench_episode.py --seeds 0:5

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache .mypy_cache
