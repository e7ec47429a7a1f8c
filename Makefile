# synchmr — the two commands of the README, and their parts.
#   make demo   set up, build, and run what the bundled demo can show today
#   make test   set up, then formatting, lints, every test and fixture check (what .ci/run runs)

SHELL := /bin/bash
CACHE ?= $(HOME)/.cache/synchmr
# Builds are shared between clones (CI's fresh clone reuses this machine's build); a new machine
# simply builds from nothing.
export CARGO_TARGET_DIR ?= $(CACHE)/target
VENV_PY := $(CACHE)/venv/bin/python
BPY_PY := $(CACHE)/bpy-venv/bin/python

# The app on the demo's reconstruction (needs a display; `xvfb-run -a make app` has none to show).
app: demo
	$(BIN) view demo/orbit-out

.PHONY: setup setup-run build demo app peers bench bench-priors bench-tracking bench-disparity bench-depth-speed bench-long floor-real screenshots test check-fixtures check-exports check-dcc denoiser-fixture clean-cache

setup:
	@bash tools/setup.sh

# What running needs (system packages, ONNX Runtime), without the tests' checkers.
setup-run:
	@bash tools/setup.sh --run

# The demo, the benches and the tests share one build (the dev profile, optimised: see Cargo.toml),
# so a fresh machine compiles the dependency stack once for both README commands.
build: setup-run
	cargo build --locked

BIN := $(CARGO_TARGET_DIR)/debug/synchmr

demo: build
	$(BIN) synth --scenario orbit --seed 1 --out demo/orbit
	$(BIN) eval --priors demo/orbit
	$(BIN) run demo/orbit --out demo/orbit-out
	$(BIN) export demo/orbit-out --out demo/orbit.glb --frusta 10
	$(BIN) export demo/orbit-out --out demo/orbit.usda

# The SLAM peer (Open3D RGB-D odometry on the same frames and calibrated depth), beside ours.
peers: build
	SYNCHMR_PEERS=1 bash tools/setup.sh
	for s in orbit pan selfie crowd; do $(BIN) synth --scenario $$s --seed 1 --out /tmp/synchmr-peer-$$s && $(BIN) run /tmp/synchmr-peer-$$s --out /tmp/synchmr-peer-$$s-out >/dev/null && $(VENV_PY) tools/open3d_peer.py $(BIN) /tmp/synchmr-peer-$$s /tmp/synchmr-peer-$$s-out; done

# Who the people stage finds and follows (benches/tracking.rs, in the test build's profile): the
# real clips of ../shared/data/real/ (tracks and each one's coverage), then synthetic videos of every
# scenario against their truth (IDF1, identity switches, coverage) with both detectors.
# SEEDS=N, FRAMES=N, DETECTORS=movenet,blazepose,both and SCENARIOS=orbit,... set the synthetic part.
bench-tracking: setup
	cargo bench --profile dev --locked --bench tracking

# Accuracy over many seeds (docs/BENCH.md): synth + run + eval, median and worst per scenario.
# SEEDS=5, SCENARIOS=orbit,pan,selfie,crowd,long,static, PRIORS=FILE (the simulated priors' knobs) and
# SET="key=value …" (run config) choose what runs; bench-priors measures only the priors.
bench: setup
	cargo build --locked
	$(VENV_PY) tools/bench.py $(CARGO_TARGET_DIR)/debug/synchmr --seeds $(or $(SEEDS),5) \
	  --scenarios $(or $(SCENARIOS),orbit,pan,selfie,crowd,long,static) \
	  $(if $(PRIORS),--priors-config $(PRIORS)) $(foreach s,$(SET),--set $(s))

bench-priors: setup
	cargo build --locked
	$(VENV_PY) tools/bench.py $(CARGO_TARGET_DIR)/debug/synchmr --priors --seeds $(or $(SEEDS),5) \
	  --scenarios $(or $(SCENARIOS),orbit,pan,selfie,crowd,long,static) $(if $(PRIORS),--priors-config $(PRIORS))

# Depth calibration on disparity priors (depth.kind = "disparity"): disparity space against depth
# space on the same sequences, and the SLAM against metric priors; 5 seeds × every scenario.
bench-disparity: setup
	cargo build --locked
	$(VENV_PY) tools/bench_disparity.py $(CARGO_TARGET_DIR)/debug/synchmr

# The depth stage's speed with Depth Anything V2 Small's fp32 and int8 files, measured on stand-ins of
# the same architecture and size (tools/build_depth_standin.py: the real files cannot be downloaded
# here; docs/MODELS.md): the orbit scenario's 120 frames (512 × 384) and, when present, 80 frames of
# ../shared/data/real/forest_walk.mp4 (512 × 288). Prints the depth stage's line of each run.
STANDIN := /tmp/synchmr-standin
bench-depth-speed: build
	SYNCHMR_STANDIN=1 bash tools/setup.sh
	$(VENV_PY) tools/build_depth_standin.py $(STANDIN)
	$(BIN) synth --scenario orbit --seed 1 --out $(STANDIN)/orbit >/dev/null
	for m in da2-small-standin da2-small-standin-int8; do \
	  rm -rf $(STANDIN)/out-$$m; \
	  $(BIN) run $(STANDIN)/orbit --out $(STANDIN)/out-$$m --priors models --to depth \
	    --set depth.model=$(STANDIN)/$$m.onnx --set depth.output=inverse-relative | grep '^depth ' | sed "s|^|orbit 512x384 $$m: |" || exit 1; \
	  if [ -f $(or $(REAL),../shared/data/real)/forest_walk.mp4 ]; then \
	    rm -rf $(STANDIN)/real-$$m; \
	    $(BIN) run $(or $(REAL),../shared/data/real)/forest_walk.mp4 --out $(STANDIN)/real-$$m --to depth --set decode.max_frames=80 \
	      --set depth.model=$(STANDIN)/$$m.onnx --set depth.output=inverse-relative | grep '^depth ' | sed "s|^|forest_walk 512x288 $$m: |" || exit 1; \
	  fi; \
	done

# Long videos: time, peak memory and disk per stage at 300 … 9,000 frames (docs/PERFORMANCE.md;
# the 9,000-frame run takes about 40 minutes and 5 GB of scratch space).
bench-long: setup
	cargo build --locked
	$(VENV_PY) tools/bench_long.py $(CARGO_TARGET_DIR)/debug/synchmr --frames $(or $(FRAMES),300,1000,3000,9000)

# The floor from the people on the real clips of ../shared/data/real/ (no truth: what a user sees):
# each clip run without a depth network, then tools/check_floor_real.py (the lower foot from the
# floor, the head above the feet, the scene's points on the floor). REAL=DIR picks another folder.
floor-real: setup
	cargo build --locked
	for c in $(or $(REAL),../shared/data/real)/*.mp4; do \
	  n=$$(basename $$c .mp4); \
	  $(CARGO_TARGET_DIR)/debug/synchmr run $$c --out /tmp/synchmr-floor-$$n >/dev/null || exit 1; \
	  $(VENV_PY) tools/check_floor_real.py /tmp/synchmr-floor-$$n || exit 1; \
	done

# Regenerates the pictures in screenshots/ (README, issues).
screenshots: build
	cargo run --locked --example render_body -- screenshots/body_walking.png
	for s in orbit pan selfie crowd long static; do $(BIN) synth --scenario $$s --seed 1 --out /tmp/synchmr-shot-$$s && cp /tmp/synchmr-shot-$$s/preview.png screenshots/synth_$$s.png; done
	$(BIN) run /tmp/synchmr-shot-orbit --out /tmp/synchmr-shot-orbit-out
	xvfb-run -a -s '-screen 0 1600x1000x24' $(BIN) view /tmp/synchmr-shot-orbit-out --frame 60 --screenshot screenshots/app_orbit.png

# The tiny reference denoiser of tests/fixtures/denoiser (needs torch and onnx: TORCH_PY=python with them).
TORCH_PY ?= python3
denoiser-fixture:
	$(TORCH_PY) tools/denoiser_reference.py --export tests/fixtures/denoiser/reference_tiny.onnx --golden tests/fixtures/denoiser/reference_tiny_golden.npz --width 32 --layers 2 --heads 4 --randomize-heads

check-fixtures: setup
	$(VENV_PY) tools/check_fixtures.py

# glTF-Validator, usd-core validators and skinning round trips on exports of every scenario.
check-exports: setup
	cargo build --locked
	$(VENV_PY) tools/check_exports.py $(CARGO_TARGET_DIR)/debug/synchmr $(CACHE)/node/node_modules

# The exports opened in Blender (bpy 4.5.17) through their import scripts: armatures, skinned
# vertices, BVH joints, cameras, fps and range, FBX written and read back; planted defects caught.
check-dcc: setup
	cargo build --locked
	$(BPY_PY) tools/check_dcc.py $(CARGO_TARGET_DIR)/debug/synchmr

test: setup
	cargo fmt --check
	cargo clippy --all-targets --locked -- -D warnings
	cargo test --locked --all-targets
	$(VENV_PY) -m py_compile tools/denoiser_reference.py
	$(VENV_PY) tools/check_fixtures.py
	$(VENV_PY) tools/check_exports.py $(CARGO_TARGET_DIR)/debug/synchmr $(CACHE)/node/node_modules
	$(BPY_PY) tools/check_dcc.py $(CARGO_TARGET_DIR)/debug/synchmr

clean-cache:
	rm -rf $(CARGO_TARGET_DIR)
