# The two commands: `make demo` runs the main job offline, `make test` the tests.
# Both set up what they need first (scripts/bootstrap.sh, idempotent).
PY := .venv/bin/python

.PHONY: setup demo test bench up proto compose clean

setup:
	@bash scripts/bootstrap.sh

demo: setup
	$(PY) -m resem3d.cli demo

test: setup
	$(PY) -m pytest -q

up: setup
	$(PY) -m resem3d.cli up

bench: setup
	$(PY) -m resem3d.cli bench transport

proto: setup
	$(PY) -m resem3d.protogen

compose: setup
	$(PY) -m resem3d.cli compose --write

clean:
	rm -rf runs .pytest_cache
