# The two set-up commands of the README: `make demo` and `make test`.
PY      ?= python3.11
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed

.PHONY: install demo test test-all bench lint clean

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.14.1 torchvision==0.29.1
	$(BIN)/pip install -q -e '.[dev]'
	@touch $(STAMP)

install: $(STAMP)

# The demo is the quickstart experiment (conf/quickstart.yaml): play data of DemonAttack and
# SpaceInvaders -> vep, tcn and random encoders -> frozen-encoder PPO on Phoenix for each ->
# outputs/quickstart/report.md. A re-run keeps finished stages and resumes the others.
demo: $(STAMP)
	$(BIN)/navlab-quickstart

lint: $(STAMP)
	$(BIN)/ruff check .

test: $(STAMP) lint
	$(BIN)/pytest

test-all: $(STAMP) lint
	$(BIN)/pytest -m ''

bench: $(STAMP)
	$(BIN)/pip install -q -e '.[dev,bench]'
	$(BIN)/python -m benchmarks.run

clean:
	rm -rf outputs multirun .pytest_cache .ruff_cache
