# The two commands a new user needs:  `make demo`  and  `make test`  (each sets up .venv first).
.PHONY: setup demo test test-fast bench
PY := .venv/bin/python
RUN ?= runs/demo-$(shell date +%Y%m%d-%H%M%S)

setup:
	bash scripts/setup.sh

demo: setup  ## a ~3-minute CPU run of DreamSAC on the pendulum probe: writes $(RUN)/ and $(RUN)/eval/
	.venv/bin/dreamsac train --env probe:pendulum --method dreamsac --preset demo --logdir $(RUN)
	.venv/bin/dreamsac evaluate $(RUN) --episodes 2 --max-steps 120 --windows 8 --no-tsne --vpt-sequences 4
	$(PY) scripts/demo_verdict.py $(RUN)

test: setup  ## the whole test suite (CI runs exactly this), then its 15 slowest tests; one process per core (pytest-xdist), one torch thread each
	OMP_NUM_THREADS=1 $(PY) -m pytest -q -n auto --durations=15

test-fast: setup  ## the fast tier while editing: every test not marked slow (under 2 minutes on 2 cores)
	OMP_NUM_THREADS=1 $(PY) -m pytest -q -n auto -m "not slow"

bench: setup  ## benchmark scripts (print JSON)
	$(PY) benchmarks/bench_update.py --preset tiny --sizes tiny --rounds 3 \
	    --methods dreamerv3 dreamsac dreamsac@dreamsac.imag_second_order=false
	$(PY) benchmarks/bench_update.py --match dreamerv3-torch --methods dreamerv3 --rounds 2 --repeats 2
	$(PY) benchmarks/bench_update.py --sizes 12m --batch 16 --precisions bfloat16 --repeats 1
	$(PY) benchmarks/bench_update.py --preset paper --sizes 12m --batch 50 --methods dreamsac --precisions bfloat16 --repeats 1
	$(PY) benchmarks/bench_imagine.py --preset tiny --rounds 3
	$(PY) benchmarks/bench_parts.py --preset tiny --rounds 3
	$(PY) benchmarks/bench_collect.py
