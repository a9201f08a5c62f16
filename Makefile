# Two commands a new user needs: `make serve` and `make test`. Both create .venv on first use.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
EXTRAS ?= serve,train,loadtest,dev
comma  := ,
STAMP  := $(VENV)/.installed-$(subst $(comma),-,$(EXTRAS))

.PHONY: install test lint serve data preview bench-world clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e ".[$(EXTRAS)]"
	touch $@

install: $(STAMP)

test: $(STAMP)
	$(PY) -m ruff check .
	$(PY) -m pytest -q

lint: $(STAMP)
	$(PY) -m ruff check . && $(PY) -m ruff format --check .

# The service arrives with issue 4; until then `make serve` renders the world's preview.
serve: $(STAMP)
	$(PY) -m model.world preview --seed 0 --out preview.png

data: $(STAMP)
	$(PY) -m model.world generate --split train --out data/world
	$(PY) -m model.world generate --split val --out data/world

preview: $(STAMP)
	$(PY) -m model.world preview --seed 0 --out preview.png

bench-world: $(STAMP)
	$(PY) -m model.world bench

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
