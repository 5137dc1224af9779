# The README's two commands: `make demo` and `make test`. Each makes its own virtual
# environment (.venv) and installs the package into it first, with the versions of
# constraints.txt.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-fast regenerate bench clean

# constraints.txt pins the exact SymPy that printed generated/; pyproject.toml gives library
# users a range. setuptools >= 77 in the venv builds the wheel of tests/test_packaging.py.
$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip 'setuptools>=77'
	$(BIN)/pip install --quiet -c constraints.txt -e '.[test,dask]'
	# byte-compiled once, as pip does for an installed package: an editable install under
	# PYTHONDONTWRITEBYTECODE (set in many containers) would compile it in every process
	$(BIN)/python -m compileall -q twsbgen
	touch $(STAMP)

# The per-law GA-tuned gains (one file per law, same budget, bounds and objective), compared on
# both cases of Sec. 4.1 and analysed from the same files; the untuned gains of Figs. 7-9; the
# Sec. 4.2 experiment robot without and with the attached 0.4 kg item.
# The checkout's own package (python -m from the checkout), whichever twsbgen the venv's script points at.
TWSBGEN = $(BIN)/python -m twsbgen.cli
TUNED := pd=examples/tuned_pd.toml,npd=examples/tuned_npd.toml,anpd=examples/tuned_anpd.toml

demo: $(STAMP)
	$(TWSBGEN) derive examples/paper_sim.toml --out out/demo/model
	for case in 1 2; do \
		$(TWSBGEN) simulate examples/paper_sim.toml --controller examples/tuned_anpd.toml \
			--case $$case --compare $(TUNED) --out out/demo/case$$case || exit 1; \
		$(TWSBGEN) simulate examples/paper_sim.toml --controller examples/paper_untuned_gains.toml \
			--case $$case --compare pd,npd,anpd --out out/demo/untuned/case$$case || exit 1; \
	done
	$(TWSBGEN) simulate examples/experiment.toml --controller examples/experiment_gains.toml \
		--case 1 --compare pd,npd,anpd --out out/demo/experiment/case1
	$(TWSBGEN) simulate examples/experiment_mass.toml --controller examples/experiment_gains.toml \
		--case 1 --compare pd,npd,anpd --out out/demo/experiment/case2
	# stable with margins (analyze --require-stable); NPD has no linear form to pass it on
	for law in pd npd anpd; do \
		$(TWSBGEN) analyze examples/paper_sim.toml --controller examples/tuned_$$law.toml \
			$$([ $$law = npd ] || echo --require-stable) --out out/demo/analysis/$$law || exit 1; \
	done
	@echo "demo results are in out/demo/: model/model.md, case1/comparison.md, case2/comparison.md" \
		"(per-law tuned gains), untuned/case{1,2}/comparison.md (Figs. 7-9), experiment/case{1,2}/comparison.md" \
		"(Sec. 4.2, case 2 with the 0.4 kg item), analysis/{pd,npd,anpd}/analysis.md"

# Everything, as CI runs it (.ci/run).
# The tests run on every core (pytest-xdist; TEST_WORKERS=0 runs them in this process, one by
# one); worksteal balances the few long tests against the many short ones.
TEST_WORKERS ?= auto
PYTEST = $(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist worksteal

test: $(STAMP)
	$(PYTEST)

# What a developer runs first: unit tests and one small run of each command, in about a minute
# (the tiers: pyproject.toml's markers; README, "Tests"). Keep FAST in benchmarks/suite_bench.py
# the same. Its on-disk caches (derived models, compiled loops, plots) are kept between runs in
# .cache/test-fast: every key holds the source of the modules that build its entry and the
# tools' versions (twsbgen/cache.py), so a change is never answered from a stale entry, and the
# second run skips the derivations and compilations (a cold run: TWSBGEN_CACHE_DIR=/tmp/x).
# make test (CI) starts from an empty cache.
TEST_CACHE ?= $(CURDIR)/.cache/test-fast
test-fast: $(STAMP)
	mkdir -p $(TEST_CACHE) && TWSBGEN_CACHE_DIR=$${TWSBGEN_CACHE_DIR:-$(TEST_CACHE)} $(PYTEST) -m "not slow"

regenerate: $(STAMP)
	$(BIN)/python -m twsbgen.regenerate

bench: $(STAMP)
	for b in benchmarks/*_bench.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) out .pytest_cache
