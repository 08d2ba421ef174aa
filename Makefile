# The two commands a new user runs: `make quickstart` and `make test`. Both set up .venv first.
VENV ?= .venv
PY := $(VENV)/bin/python
DSDYN := $(VENV)/bin/dsdyn
STAMP := $(VENV)/.dsdyn-installed
QS := data/quickstart

.PHONY: setup quickstart demo test test-all lint bench clean

$(STAMP): pyproject.toml scripts/setup.sh
	VENV=$(VENV) scripts/setup.sh
	touch $(STAMP)

setup: $(STAMP)

## The whole pipeline on two tasks with the commands' defaults, trained briefly (7 minutes on 2 cores, set up):
## demonstrations, flow, the estimate-head planner, a refiner, the planner under latency (its own
## future-state execution and naive execution as the baseline), profile and a real-time run.
QS_TASKS := conveyor_pick,dynamic_drop
QA := artifacts/quickstart
quickstart: $(STAMP)
	$(DSDYN) generate-demos --task $(QS_TASKS) --episodes 30 --out $(QS)/demos --workers 2 --overwrite
	$(DSDYN) extract-flow --data $(QS)/demos --out $(QS)/flow --workers 2 --overwrite
	$(DSDYN) train-planner --data $(QS)/flow --out $(QA)/planner --perception-steps 150 --steps 1500 \
		--rollout-every 0 --cache-dir $(QS)/cache --overwrite
	$(DSDYN) train-refiner --planner $(QA)/planner --task $(QS_TASKS) --data $(QS)/demos --out $(QA)/refiner \
		--delay 4 --execute 4 --env-steps 3000 --eval-every 3000 --eval-episodes 2 --overwrite
	$(DSDYN) eval --method dsdyn-no-refiner --planner $(QA)/planner --tasks $(QS_TASKS) --episodes 10 \
		--delay 0,4 --workers 2 --record-rerun 2 --out $(QA)/eval/future --overwrite
	$(DSDYN) eval --method dsdyn-no-refiner --scheme naive --planner $(QA)/planner --tasks $(QS_TASKS) \
		--episodes 10 --delay 0,4 --workers 2 --out $(QA)/eval/naive --overwrite
	$(DSDYN) eval --method dsdyn --planner $(QA)/planner --refiner $(QA)/refiner --tasks $(QS_TASKS) \
		--episodes 10 --delay 0,4 --workers 2 --video 2 --out $(QA)/eval/dsdyn --overwrite
	$(DSDYN) eval report $(QA)/eval/future $(QA)/eval/naive $(QA)/eval/dsdyn --out $(QA)/eval/report --overwrite
	$(DSDYN) profile --planner $(QA)/planner --refiner $(QA)/refiner --iters 100 --out $(QA)/profile --overwrite
	$(DSDYN) deploy run --planner $(QA)/planner --refiner $(QA)/refiner --task conveyor_pick --duration 5 \
		--record $(QA)/deploy.mcap --summary $(QA)/deploy.json
	@echo
	@sed -n '/^## Delay/,/^Success rate/p' $(QA)/eval/report/report.md
	@echo "dsdyn-no-refiner: the planner with its state rolled forward over the delay (future-state execution);"
	@echo "  @naive: the same planner, each new chunk simply replacing the old (the baseline); dsdyn: with the"
	@echo "  Res-Refiner (DAgger on the planner's perception, 3000 environment steps at d = 4 here; docs/refiner.md)."
	@echo "Watch rollouts: $(QA)/eval/dsdyn/videos/*.mp4 (any video player or browser);"
	@echo "  rerun $(QA)/eval/future/rerun/*.rrd (Rerun viewer); open $(QS)/demos/<task>/*.mcap or"
	@echo "  $(QS)/flow/<task>/episode_00000[0-2].mcap (with flow previews) in Foxglove (https://app.foxglove.dev,"
	@echo "  'Open local file')."
	@echo "Report and plots: $(QA)/eval/report/ ; planner: $(QA)/planner (curves.png); module latencies:"
	@echo "  $(QA)/profile/profile.md; a real-time run: $(QA)/deploy.mcap ($(QA)/deploy.json)."

## The default test suite (under 10 minutes on 2 cores); CI runs exactly this.
## The shipped policy (pretrained/dynbench-v1: the headline planner and its default refiner, trained on
## DynBench v1), no training: two tasks at delay 4 on test seeds, with a video of each.
demo: $(STAMP)
	$(DSDYN) eval --method dsdyn --planner dynbench-v1 --refiner dynbench-v1 --tasks $(QS_TASKS) --episodes 5 \
		--delay 4 --split test --workers 2 --video 1 --out artifacts/demo --overwrite
	@sed -n '/^## Delay/,/^Success rate/p' artifacts/demo/report.md
	@echo "videos: artifacts/demo/videos/"

test: $(STAMP)
	$(PY) -m pytest

## Also the slow tests (every expert on more seeds).
test-all: $(STAMP)
	$(PY) -m pytest -m "slow or not slow"

lint: $(STAMP)
	$(VENV)/bin/ruff check dsdyn tests benchmarks experiments

bench: $(STAMP)
	$(PY) benchmarks/control_step.py
	$(PY) benchmarks/demo_generation.py
	$(PY) benchmarks/expert_success.py
	$(PY) benchmarks/flow_speed.py
	$(PY) benchmarks/planner_speed.py

clean:
	rm -rf $(QS) $(QA) artifacts/demo .pytest_cache
