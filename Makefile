# Quick start:  make demo  |  make test
# Both create .venv on first use and install tdrl into it; a second run installs nothing
# (the stamp file is newer than pyproject.toml and constraints.txt).

PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip --disable-pip-version-check -q
comma  := ,
EXTRAS ?= dev,video,grasp,atari,mujoco,docs,sweep,export,track
STAMP  := $(VENV)/.installed-$(subst $(comma),-,$(EXTRAS))

.PHONY: demo docs test lint install clean

$(STAMP): pyproject.toml constraints.txt
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -c constraints.txt "torch==2.13.0"
	$(PIP) install -c constraints.txt -e ".[$(EXTRAS)]"
	@rm -f $(VENV)/.installed-*
	@touch $@

install: $(STAMP)

DEMO   := runs/demo
TDRL   := $(VENV)/bin/tdrl

# a short tour of the product: the lecture's grid world solved exactly, DQN trained
# on CartPole to a return of 500 with its learning curve, a video of the shipped grasping policy.
# DQN runs the first 40k steps of the preset's 50k (ε still reaches its floor at 8k steps):
# every seed of benchmarks/results/dqn/cartpole_preset_solved.json evaluates 500 by then.
demo: $(STAMP)
	@rm -rf $(DEMO)
	$(TDRL) train q_iteration --env tdrl/GridWorld-v0 --quiet --run-dir $(DEMO)/gridworld
	$(TDRL) train dqn --env CartPole-v1 --seed 0 --total-steps 40000 --exploration-fraction 0.2 \
	    --quiet --run-dir $(DEMO)/dqn-cartpole
	$(TDRL) eval $(DEMO)/dqn-cartpole --checkpoint $(DEMO)/dqn-cartpole/checkpoints/best.pt --episodes 10
	$(TDRL) plot $(DEMO)/dqn-cartpole --metric eval/return_mean --out $(DEMO)/dqn-cartpole/learning_curve.png
	$(TDRL) eval pretrained/ga_ddpg --episodes 1 --video $(DEMO)/grasp-video
	@echo
	@echo "grid world:  V* and greedy policy  $(DEMO)/gridworld/values_policy.png"
	@echo "DQN:         best policy           $(DEMO)/dqn-cartpole/checkpoints/best.pt"
	@echo "             learning curve        $(DEMO)/dqn-cartpole/learning_curve.png"
	@echo "             metrics               $(DEMO)/dqn-cartpole/metrics.csv  (tensorboard --logdir $(DEMO))"
	@echo "grasping:    video                 $(DEMO)/grasp-video/"
	@echo "next:        tdrl list; tdrl train sac --env Pendulum-v1; docs: make docs"

# the documentation site, built with --strict so a broken link fails (into build/site)
docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict --site-dir build/site
	@echo "open build/site/index.html"

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/pytest

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache
