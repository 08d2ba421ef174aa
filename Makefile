# The two commands a new user runs: `make quickstart` and `make test`. Both set up .venv first.
VENV ?= .venv
PY := $(VENV)/bin/python
DSDYN := $(VENV)/bin/dsdyn
STAMP := $(VENV)/.dsdyn-installed
QS := data/quickstart

.PHONY: setup quickstart test test-all lint bench clean

$(STAMP): pyproject.toml scripts/setup.sh
	VENV=$(VENV) scripts/setup.sh
	touch $(STAMP)

setup: $(STAMP)

## The whole pipeline that exists so far, on a small default (a few minutes on 2 cores).
quickstart: $(STAMP)
	$(DSDYN) generate-demos --task conveyor_pick,rolling_ball --episodes 4 --out $(QS)/demos --workers 2 --overwrite
	$(DSDYN) extract-flow --in $(QS)/demos --out $(QS)/flow --overwrite
	$(DSDYN) train-planner --data $(QS)/flow --out artifacts/quickstart/planner --preset cpu --steps 300 \
		--cache-dir $(QS)/cache --overwrite
	$(DSDYN) train-refiner --planner artifacts/quickstart/planner --task conveyor_pick --demos $(QS)/demos \
		--out artifacts/quickstart/refiner --preset cpu --env-steps 300 --max-demos 4 --eval-every 300 \
		--eval-episodes 2 --overwrite
	$(DSDYN) eval --method dsdyn-no-refiner --planner artifacts/quickstart/planner --tasks conveyor_pick,rolling_ball \
		--episodes 2 --delay 0,2 --out artifacts/quickstart/eval/no-refiner --overwrite
	$(DSDYN) eval --method dsdyn --planner artifacts/quickstart/planner --refiner artifacts/quickstart/refiner \
		--tasks conveyor_pick,rolling_ball --episodes 2 --delay 0,2 --out artifacts/quickstart/eval/dsdyn --overwrite
	$(DSDYN) eval report artifacts/quickstart/eval/no-refiner artifacts/quickstart/eval/dsdyn \
		--out artifacts/quickstart/eval/report --overwrite
	$(DSDYN) profile --planner artifacts/quickstart/planner --refiner artifacts/quickstart/refiner --iters 100 \
		--out artifacts/quickstart/profile --overwrite
	$(DSDYN) deploy run --planner artifacts/quickstart/planner --refiner artifacts/quickstart/refiner \
		--task conveyor_pick --duration 5 --record artifacts/quickstart/deploy.mcap \
		--summary artifacts/quickstart/deploy.json
	@echo
	@echo "Demonstrations are in $(QS)/demos/<task>/episode_*.mcap, their optical flow in $(QS)/flow/."
	@echo "View them: open a file in Foxglove (https://app.foxglove.dev, 'Open local file'): cameras, robot"
	@echo "state and actions in the demos; /flow/<camera>/preview (polar-mapped flow) in the flow files."
	@echo "The planner checkpoint is artifacts/quickstart/planner/model (curves: artifacts/quickstart/planner/curves.png)."
	@echo "The refiner: artifacts/quickstart/refiner (curve.png). Evaluation, planner alone and with the refiner:"
	@echo "  artifacts/quickstart/eval/report/report.md (a 300-step planner and refiner: expect low success)."
	@echo "Module latencies: artifacts/quickstart/profile/profile.md. A real-time run: artifacts/quickstart/deploy.mcap"
	@echo "  (dsdyn info artifacts/quickstart/deploy.mcap; its loop rate and jitter in artifacts/quickstart/deploy.json)."

## The default test suite (under 10 minutes on 2 cores); CI runs exactly this.
test: $(STAMP)
	$(PY) -m pytest

## Also the slow tests (every expert on more seeds).
test-all: $(STAMP)
	$(PY) -m pytest -m "slow or not slow"

lint: $(STAMP)
	$(VENV)/bin/ruff check dsdyn tests benchmarks

bench: $(STAMP)
	$(PY) benchmarks/control_step.py
	$(PY) benchmarks/demo_generation.py
	$(PY) benchmarks/expert_success.py
	$(PY) benchmarks/flow_speed.py
	$(PY) benchmarks/planner_speed.py

clean:
	rm -rf $(QS) artifacts/quickstart .pytest_cache
