# dragonpick: every target creates .venv and installs the project into it on first use.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: demo test lint bench train train-plain-v1 train-proposal train-proposal-living report report-proposal report-living report-living-trained paper eval-baselines clean zoo3

$(STAMP): pyproject.toml
	@command -v $(PY) >/dev/null || { echo "need $(PY) on PATH"; exit 2; }
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[train,test,ray,viz,zoo]"
	@$(MAKE) --no-print-directory gl browser arm
	touch $(STAMP)

# Headless rendering: Mesa's EGL (llvmpipe). Installed from Debian's packages when missing.
.PHONY: gl
gl:
	@if ! ldconfig -p | grep -q libEGL_mesa; then \
	  if command -v apt-get >/dev/null && [ "$$(id -u)" = 0 ]; then \
	    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 >/dev/null) \
	      || echo "warning: could not install Mesa EGL; rendering tests will fail"; \
	  else echo "warning: Mesa EGL missing (apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri)"; fi; \
	fi

# The replay's browser test (tests/eval/test_replay.py) opens the page in Debian's chromium.
.PHONY: browser
browser:
	@if ! command -v chromium >/dev/null; then \
	  if command -v apt-get >/dev/null && [ "$$(id -u)" = 0 ]; then \
	    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) \
	      || echo "warning: could not install chromium; the replay's browser test will fail"; \
	  else echo "warning: chromium missing (apt-get install chromium)"; fi; \
	fi

# The STM32 firmware (issue 18): Debian's Cortex-M toolchain and QEMU, for `make firmware` and its tests.
.PHONY: arm firmware
arm:
	@if ! command -v arm-none-eabi-gcc >/dev/null || ! command -v qemu-system-arm >/dev/null; then \
	  if command -v apt-get >/dev/null && [ "$$(id -u)" = 0 ]; then \
	    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm >/dev/null) \
	      || echo "warning: could not install the ARM toolchain and QEMU; the firmware tests will fail"; \
	  else echo "warning: ARM toolchain or QEMU missing (apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm)"; fi; \
	fi

# The firmware core's host library (for the emulator) and the Cortex-M4F image, into build/firmware/ (docs/firmware.md)
firmware: $(STAMP)
	$(MAKE) -C policies/deploy/firmware all PY=$(abspath $(BIN)/python)

demo: $(STAMP)
	$(BIN)/python -m eval.demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

# ruff (settings in pyproject.toml): lint rules, then the formatter's check; `ruff format` fixes the latter.
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

bench: $(STAMP)
	$(BIN)/python -m eval.bench

paper: $(STAMP)
	$(BIN)/python -m eval.paper

train: $(STAMP)
	$(BIN)/python -m training --config training/configs/ppo_best4.yaml --out runs/ppo_best4

# Plain PPO from scratch on v1, no planner or teacher (issue 15's reference; docs/reports/training.md)
train-plain-v1: $(STAMP)
	$(BIN)/python -m training --config training/configs/ppo_plain_v1.yaml --out runs/ppo_plain_v1

# The planner-free policy (issue 15): demonstrations, regression, PPO on the one-step proposal (~25 min)
train-proposal: $(STAMP)
	$(BIN)/python -m training.proposal_train --config training/configs/proposal_ppo8.yaml --out runs/proposal_ppo8

# The planner-free policy of the living orchard (issue 16): the same recipe in the `living` preset,
# live camera, push fallback (~30 min)
train-proposal-living: $(STAMP)
	$(BIN)/python -m training.proposal_train --config training/configs/proposal_living8.yaml --out runs/proposal_living8

# rl-zoo3: each SB3 algorithm of training/configs/rl_zoo3/ on one env, logs under runs/zoo3 (compare:
# tensorboard --logdir runs/zoo3/tb); ZOO_STEPS=300 for a quick check. --conf-file is needed: without
# it rl-zoo3 silently trains its `default` entry.
ZOO_ALGOS ?= ppo a2c sac td3
ZOO_ENV ?= DragonFruitPick-v0
zoo3: $(STAMP)
	for a in $(ZOO_ALGOS); do $(BIN)/python -m rl_zoo3.train --algo $$a --env $(ZOO_ENV) --gym-packages envs --conf-file training/configs/rl_zoo3/$$a.yml -f runs/zoo3 -tb runs/zoo3/tb --seed 0 --device cpu --num-threads 1 --eval-episodes 20 $(if $(ZOO_STEPS),-n $(ZOO_STEPS)) || exit 1; done

# The committed reports: 500-episode comparisons at the default and heavy mixes (both baselines, the
# planner with 4 attempts, the shipped policy's planner alone as its ablation, the one-attempt
# residual and its planner), a held-out seed, the planner-free via-point baselines on the same seeds,
# why each failed, the picking cycle, the deployment check (50 scenes fault-free, the first 20 again
# on a noisy line), and the shipped policy's model card (after `make train`).
SHIPPED := ppo_best4
COMPARED := scripted,rrt_connect,rrt_connect_best4,rrt_connect_checked,rrt_connect_checked_best4,ppo_shielded,$(SHIPPED)
ANALYZED := rrt_connect rrt_connect_checked_best4 $(SHIPPED)
# the planner-free via-point baselines (uniform proposals), the reference of a learned proposer (issue 15)
VIA := via_random8,via_random32,via_random2048
# the planner-free proposal policy on v1 (issue 15), its network before PPO, and uniform proposals at
# the same K and larger: the network's and PPO's shares, same seeds, same decision
PROPOSAL := proposal_ppo8
PLANNER_FREE := blend_random8,blend_random32,blend_random2048,$(PROPOSAL)_pretrain,$(PROPOSAL),blend_random8+refine,$(PROPOSAL)+refine
report: $(STAMP)
	$(BIN)/python -m eval --compare $(COMPARED) --episodes 500 --mix default --seed 1 --out docs/reports/eval_default
	$(BIN)/python -m eval --compare $(COMPARED) --episodes 500 --mix heavy --seed 2 --out docs/reports/eval_heavy
	$(BIN)/python -m eval --compare scripted,rrt_connect,rrt_connect_checked_best4,$(SHIPPED) --episodes 500 --mix default --seed 5 --out docs/reports/eval_holdout
	$(BIN)/python -m eval --compare $(VIA) --episodes 500 --mix default --seed 1 --out docs/reports/via_default
	$(BIN)/python -m eval --compare $(VIA) --episodes 500 --mix heavy --seed 2 --out docs/reports/via_heavy
	for p in $(ANALYZED); do $(BIN)/python -m eval.failures docs/reports/eval_default/$$p --draws 8 || exit 1; done
	for p in $(ANALYZED); do $(BIN)/python -m eval.failures docs/reports/eval_heavy/$$p --draws 4 || exit 1; done
	$(BIN)/python -m eval --policy $(SHIPPED) --episodes 60 --cycle --seed 3 --out docs/reports/cycle
	$(BIN)/python -m eval.deploy_check --policy $(SHIPPED) --scenes 50 --noisy 20 --out docs/reports/deploy_check
	$(BIN)/python -m training.report --run runs/$(SHIPPED) --eval docs/reports/eval_default docs/reports/eval_heavy
	$(MAKE) --no-print-directory report-proposal
	$(MAKE) --no-print-directory report-living

# The planner-free policy's reports (after `make train-proposal` for its model card)
report-proposal: $(STAMP)
	$(BIN)/python -m eval --compare $(PLANNER_FREE) --episodes 500 --mix default --seed 1 --out docs/reports/proposal_default
	$(BIN)/python -m eval --compare $(PLANNER_FREE) --episodes 500 --mix heavy --seed 2 --out docs/reports/proposal_heavy
	$(BIN)/python -m eval --compare blend_random8,$(PROPOSAL),blend_random8+refine,$(PROPOSAL)+refine --episodes 500 --mix default --seed 5 --out docs/reports/proposal_holdout
	$(BIN)/python -m eval.failures docs/reports/proposal_default/$(PROPOSAL) --draws 0
	$(BIN)/python -m eval.failures docs/reports/proposal_heavy/$(PROPOSAL) --draws 0
	$(BIN)/python -m eval.failures docs/reports/proposal_default/$(PROPOSAL)_refine --draws 0
	$(BIN)/python -m eval.failures docs/reports/proposal_heavy/$(PROPOSAL)_refine --draws 0
	$(BIN)/python -m eval --policy $(PROPOSAL) --episodes 500 --cycle --seed 3 --out docs/reports/cycle_proposal
	$(BIN)/python -m eval --policy $(PROPOSAL)+refine --episodes 500 --cycle --seed 3 --out docs/reports/cycle_proposal_refine
	$(BIN)/python -m eval.deploy_check --policy $(PROPOSAL) --scenes 50 --noisy 20 --out docs/reports/deploy_check_proposal
	$(BIN)/python -m eval.deploy_check --policy $(PROPOSAL)+refine --scenes 50 --noisy 20 --out docs/reports/deploy_check_proposal_refine
	$(BIN)/python -m training.proposal_report --run runs/$(PROPOSAL) --eval docs/reports/proposal_default docs/reports/proposal_heavy docs/reports/proposal_holdout --beside docs/reports/plain_ppo_v1/learning_curve.csv --note-file docs/reports/proposal_note.md

# The living orchard (issue 16, docs/living.md): the wind presets' sway, the baselines (the planner on
# the reset snapshot, the one that re-plans when the camera's view changes, the straight push) at the
# living mix in each wind, and issue 15's planner-free policy there with the reset camera it was trained on,
# alone and with the push fallback (where no candidate keeps clear, straight through), beside uniform
# proposals and the baselines in that same world, and the fallback in the still orchard (no loss there)
LIVING_BASELINES := scripted,rrt_connect,rrt_connect_replan
report-living: $(STAMP)
	$(BIN)/python -m eval.sway --episodes 20 --seed 0 --out docs/reports/sway
	$(BIN)/python -m eval --compare $(LIVING_BASELINES) --world living --episodes 500 --seed 1 --out docs/reports/living_windy
	$(BIN)/python -m eval --compare $(LIVING_BASELINES) --world eval/worlds/living_breeze.yaml --episodes 200 --seed 1 --out docs/reports/living_breeze
	$(BIN)/python -m eval --compare $(LIVING_BASELINES) --world eval/worlds/living_calm.yaml --episodes 200 --seed 1 --out docs/reports/living_calm
	$(BIN)/python -m eval --compare blend_random8,$(PROPOSAL) --world eval/worlds/living_reset_camera.yaml --episodes 500 --seed 1 --out docs/reports/living_proposal
	$(BIN)/python -m eval --compare blend_random8+push,$(PROPOSAL)+push --world eval/worlds/living_reset_camera.yaml --episodes 500 --seed 1 --out docs/reports/living_push
	$(BIN)/python -m eval --compare $(LIVING_BASELINES) --world eval/worlds/living_reset_camera.yaml --episodes 500 --seed 1 --out docs/reports/living_reset_baselines
	$(BIN)/python -m eval.failures docs/reports/living_push/$(PROPOSAL)_push --draws 0
	$(BIN)/python -m eval --compare $(PROPOSAL),$(PROPOSAL)+push --episodes 500 --mix default --seed 1 --out docs/reports/push_still_default
	$(MAKE) --no-print-directory report-living-trained

# The planner-free policy trained in the living orchard (after `make train-proposal-living` for its model
# card): the living mix with its live camera beside its network before PPO and uniform proposals with the
# same push fallback (the network's and PPO's shares; the baselines of these seeds: living_windy), each
# wind preset, the still default mix through the same camera (issue 15's policy there: push_still_default),
# why it failed, 50 scenes through the emulator's living twin and the serial stack, and its model card
LIVING_POLICY := proposal_living8
LIVING_COMPARED := blend_random8+push,$(LIVING_POLICY)_pretrain,$(LIVING_POLICY)
report-living-trained: $(STAMP)
	$(BIN)/python -m eval --compare $(LIVING_COMPARED) --world living --episodes 500 --seed 1 --out docs/reports/living_trained
	$(BIN)/python -m eval --compare $(LIVING_POLICY) --world eval/worlds/living_breeze.yaml --episodes 200 --seed 1 --out docs/reports/living_trained_breeze
	$(BIN)/python -m eval --compare $(LIVING_POLICY) --world eval/worlds/living_calm.yaml --episodes 200 --seed 1 --out docs/reports/living_trained_calm
	$(BIN)/python -m eval --compare $(LIVING_POLICY) --world eval/worlds/still_live_camera.yaml --episodes 500 --seed 1 --out docs/reports/living_trained_still
	$(BIN)/python -m eval.failures docs/reports/living_trained/$(LIVING_POLICY) --draws 0
	$(BIN)/python -m eval.deploy_check --policy $(LIVING_POLICY) --world living --scenes 50 --out docs/reports/deploy_check_living
	$(BIN)/python -m training.proposal_report --run runs/$(LIVING_POLICY) --eval docs/reports/living_trained docs/reports/living_trained_breeze docs/reports/living_trained_calm docs/reports/living_trained_still --note-file docs/reports/living_trained_note.md

clean:
	rm -rf $(VENV) runs .pytest_cache .hypothesis
