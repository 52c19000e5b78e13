# Two commands: `make bench` and `make test`. Both create .venv on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: bench test lint clean

$(STAMP): pyproject.toml
	test -d $(VENV) || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

bench: $(STAMP)
	MPLBACKEND=Agg $(BIN)/legfg bench slip-table1

test: $(STAMP)
	$(BIN)/ruff check legfg factors problems tests
	MPLBACKEND=Agg $(BIN)/pytest tests --nbmake notebooks

lint: $(STAMP)
	$(BIN)/ruff check legfg factors problems tests

clean:
	rm -rf $(VENV) build *.egg-info
