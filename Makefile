# dragonpick: every target creates .venv and installs the project into it on first use.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: demo test bench train report paper eval-baselines clean

$(STAMP): pyproject.toml
	@command -v $(PY) >/dev/null || { echo "need $(PY) on PATH"; exit 2; }
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[test]"
	@$(MAKE) --no-print-directory gl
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

demo: $(STAMP)
	$(BIN)/python -m eval.demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python -m eval.bench

paper: $(STAMP)
	$(BIN)/python -m eval.paper

train: $(STAMP)
	$(BIN)/python -m training --config training/configs/ppo_shielded.yaml --out runs/ppo_shielded

# The committed reports: 500-episode comparisons at the default and heavy mixes (both baselines, the
# shipped policy's planner alone as an ablation, the first residual policy), the picking cycle, the
# deployment check, and the shipped policy's model card (after `make train`).
COMPARED := scripted,rrt_connect,rrt_connect_checked,ppo_residual,ppo_shielded
report: $(STAMP)
	$(BIN)/python -m eval --compare $(COMPARED) --episodes 500 --mix default --seed 1 --out docs/reports/eval_default
	$(BIN)/python -m eval --compare $(COMPARED) --episodes 500 --mix heavy --seed 2 --out docs/reports/eval_heavy
	$(BIN)/python -m eval --policy ppo_shielded --episodes 60 --cycle --seed 3 --out docs/reports/cycle
	$(BIN)/python -m eval.deploy_check --policy ppo_shielded --scenes 50
	$(BIN)/python -m training.report --run runs/ppo_shielded --eval docs/reports/eval_default docs/reports/eval_heavy

clean:
	rm -rf $(VENV) runs .pytest_cache .hypothesis
