# synchmr — the two commands of the README, and their parts.
#   make demo   set up, build, and run what the bundled demo can show today
#   make test   set up, then every test and fixture check (what .ci/run runs)

SHELL := /bin/bash
CACHE ?= $(HOME)/.cache/synchmr
# Builds are shared between clones (CI's fresh clone reuses this machine's build); a new machine
# simply builds from nothing.
export CARGO_TARGET_DIR ?= $(CACHE)/target
VENV_PY := $(CACHE)/venv/bin/python

.PHONY: setup build demo test check-fixtures clean-cache

setup:
	@bash tools/setup.sh

build: setup
	cargo build --release --locked

demo: build
	@mkdir -p demo
	cargo run --release --locked --example render_body -- demo/body_walking.png
	$(CARGO_TARGET_DIR)/release/synchmr eval --est-traj tests/fixtures/evo/sim3_noisy_est.txt --gt-traj tests/fixtures/evo/sim3_noisy_gt.txt

check-fixtures: setup
	$(VENV_PY) tools/check_fixtures.py

test: setup
	cargo test --locked --all-targets
	$(VENV_PY) tools/check_fixtures.py

clean-cache:
	rm -rf $(CARGO_TARGET_DIR)
