# The two set-up commands of the README: `make demo` and `make test`.
PY      ?= python3.11
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
export OMP_NUM_THREADS ?= 2

.PHONY: install demo test test-all bench lint clean

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q torch==2.14.1 torchvision==0.29.1
	$(BIN)/pip install -q -e '.[dev]'
	@touch $(STAMP)

install: $(STAMP)

# The demo: record play data of both training games, then pretrain a TCN encoder on it.
DEMO       := outputs/demo
DEMO_DATA  := paths.data_dir=$(DEMO)/data
DEMO_PLAY  := data.frames_per_game=30000 data.shard_size=5000

demo: $(STAMP)
	$(BIN)/navlab-data $(DEMO_DATA) $(DEMO_PLAY) hydra.run.dir=$(DEMO)/data/log
	rm -rf $(DEMO)/pretrain
	$(BIN)/navlab-pretrain experiment=tcn_atari_demo $(DEMO_DATA) hydra.run.dir=$(DEMO)/pretrain

lint: $(STAMP)
	$(BIN)/ruff check .

test: $(STAMP) lint
	$(BIN)/pytest

test-all: $(STAMP) lint
	$(BIN)/pytest -m ''

bench: $(STAMP)
	$(BIN)/python -m benchmarks.run

clean:
	rm -rf outputs multirun .pytest_cache .ruff_cache
