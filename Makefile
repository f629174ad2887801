# Set-up and everyday commands. `make run` and `make test` create .venv on first use.
VENV ?= .venv
PYTHON ?= python3
BIN := $(VENV)/bin

.PHONY: run test lint bench peer-bench clean

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test]'
	touch $@

## run the main job on embedded defaults: the daemon against the digital twin for one day
run: $(BIN)/.installed
	$(BIN)/prosumer-daemon demo --days 1 --out demo-output

## run the test suite (the command CI runs): two workers, PostgreSQL cases on one of them
test: $(BIN)/.installed
	$(BIN)/pytest -n 2 --dist loadgroup

lint: $(BIN)/.installed
	$(BIN)/ruff check .
	$(BIN)/python tools/check_imports.py

bench: $(BIN)/.installed
	$(BIN)/python benchmarks/bench_mpc.py --json bench.json

## the peer table (issue 13): our MPC, EMHASS and both baselines on the reference week. EMHASS
## lives in its own venv (.venv-peer, the optional extra `peer`), never in .venv; ≈ 45 min
PEER_VENV ?= .venv-peer
$(PEER_VENV)/bin/.installed: pyproject.toml
	$(PYTHON) -m venv $(PEER_VENV)
	$(PEER_VENV)/bin/pip install -q --upgrade pip
	$(PEER_VENV)/bin/pip install -q -e '.[test,peer]'
	touch $@

peer-bench: $(PEER_VENV)/bin/.installed
	nice -n 10 $(PEER_VENV)/bin/python benchmarks/peer_emhass.py --out peer-output

clean:
	rm -rf $(VENV) $(PEER_VENV) .pytest_cache .ruff_cache .hypothesis
