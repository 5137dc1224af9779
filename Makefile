# The README's two commands: `make demo` and `make test`. Each makes its own virtual
# environment (.venv) and installs the package into it first, with the versions of
# constraints.txt.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test regenerate bench clean

# constraints.txt pins the exact SymPy that printed generated/; pyproject.toml gives library
# users a range. setuptools >= 77 in the venv builds the wheel of tests/test_packaging.py.
$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip 'setuptools>=77'
	$(BIN)/pip install --quiet -c constraints.txt -e '.[test,dask]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/twsbgen derive examples/paper_sim.toml --out out/demo/model
	$(BIN)/twsbgen simulate examples/paper_sim.toml --controller examples/tuned_gains.toml \
		--case 1 --compare pd,npd,anpd --out out/demo/case1
	$(BIN)/twsbgen simulate examples/paper_sim.toml --controller examples/tuned_gains.toml \
		--case 2 --compare pd,npd,anpd --out out/demo/case2
	$(BIN)/twsbgen analyze examples/paper_sim.toml --controller examples/anpd_gains.toml \
		--out out/demo/analysis
	@echo "demo results are in out/demo/: model/model.md, case1/comparison.md, case2/comparison.md, analysis/analysis.md"

test: $(STAMP)
	$(BIN)/python -m pytest -q

regenerate: $(STAMP)
	$(BIN)/python -m twsbgen.regenerate

bench: $(STAMP)
	for b in benchmarks/*_bench.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) out .pytest_cache
