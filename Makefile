# Two entry points (see README): `make demo` and `make test`. Both bootstrap first.
PY := .venv/bin/python
.PHONY: demo test bootstrap bootstrap-test bench

bootstrap:
	@bash scripts/bootstrap.sh

bootstrap-test:
	@bash scripts/bootstrap.sh --test

demo: bootstrap
	@$(PY) -m bunraku.demo

test: bootstrap-test
	@$(PY) -m ruff check .
	@$(PY) -m pytest -q

bench: bootstrap
	@for f in benchmarks/bench_*.py; do echo "== $$f"; $(PY) $$f || exit 1; done
