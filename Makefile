# The two commands a newcomer runs: `make demo` and `make test`.
# Both create the virtual environment (.venv) and install the project on first use.

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: demo test lint bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# runtime install only (no torch): numpy, opencv-python-headless, onnxruntime, eclipse-zenoh, openpyxl
$(VENV)/.runtime: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e .
	touch $@

# development install: tests, linters, the train extra (torch==2.13.0, CPU) and the realsense
# extra (pyrealsense2; its camera tests need libusb-1.0-0, which .ci/run installs)
$(VENV)/.dev: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e ".[dev,train,realsense]"
	touch $(VENV)/.runtime $@

demo: $(VENV)/.runtime
	$(BIN)/rgbd-detect demo $(ARGS)

test: $(VENV)/.dev
	$(BIN)/python -m pytest -q $(ARGS)

lint: $(VENV)/.dev
	$(BIN)/ruff check segmentation models training service tests bench
	$(BIN)/mypy --strict segmentation models training service

bench: $(VENV)/.dev
	for b in $$(grep -l '^if __name__ == "__main__":' bench/*.py); do $(BIN)/python $$b || exit 1; done  # not the helper modules

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache
