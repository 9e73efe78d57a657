# applefit: `make demo` runs the main job on built-in demo data, `make test` runs the tests.
# Both set up everything first (scripts/setup.sh is idempotent).
VENV := .venv
BIN := $(VENV)/bin
DEMO_OUT ?= out/demo

.PHONY: setup demo test bench clean

setup:
	@bash scripts/setup.sh dev,ros

demo: setup
	@$(BIN)/applefit demo --out $(DEMO_OUT)

test: setup
	@ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST $(BIN)/python -m pytest -q

bench: setup
	@$(BIN)/applefit bench geometry
	@$(BIN)/applefit bench accuracy
	@$(BIN)/applefit bench detect

clean:
	rm -rf out .pytest_cache .hypothesis
