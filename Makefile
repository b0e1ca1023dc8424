# Two-command start: `make test` and `make demo` each create/refresh .venv from the project's files.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv test test-fast ci lint format demo clean docker docker-test

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# torch is pinned (2.13.0 CPU build lies on disk); install it first so nothing pulls a CUDA build.
	$(BIN)/pip install -q torch==2.13.0
	$(BIN)/pip install -q -e '.[train,synth,dev,poselib,serve]'
	touch $(STAMP)

venv: $(STAMP)

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/pytest -q

# What CI runs (.ci/run): make test, then the container smoke test. Run it before handing in: a registration the
# unit tests pass can still fail the smoke test's checks (session 28's hand-in did).
ci:
	.ci/run

test-fast: $(STAMP)
	$(BIN)/pytest -q -m "not slow"

lint: $(STAMP)
	$(BIN)/ruff check . && $(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff format . && $(BIN)/ruff check --fix .

demo: $(STAMP)
	$(BIN)/python -m grip.cli.demo

# The service image (docs/deploy.md): docker/build.sh starts a private engine and bootstraps the base image
# when needed; docker-test also lints, runs and smoke-tests it (docker/smoke_test.sh, CI runs it too).
docker:
	docker/build.sh

docker-test: $(STAMP)
	docker/smoke_test.sh

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache

# The end-to-end training recipe (benchmarks/train_recipe.sh): synthetic benchmark, stage 1, stage 2, bundle,
# eval; resumable (run it again after an interruption); ~5 h on 2 cores.
.PHONY: train
train: $(STAMP)
	benchmarks/train_recipe.sh
