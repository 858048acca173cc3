# Two commands on a fresh machine, and JupyterLab (each does its own set-up):
#   make demo   train TSAC on MT10 at a short horizon; leaves the executed notebook, curves and
#               video in runs/demo/ (DEMO_NOTEBOOK=01_sac_single_task for the single-task chapter)
#   make test   the whole test suite, notebooks included
#   make lab    JupyterLab on notebooks/ (also as root), and where to open it
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
export MUJOCO_GL ?= egl
# Where torch comes from: auto (a CPU build), pypi (whatever pip resolves), or an index URL (e.g. a CUDA one).
TORCH_INDEX ?= auto
TORCH_CPU_INDEX := https://download.pytorch.org/whl/cpu

.PHONY: setup system-deps test demo lab figures lint clean

# Debian packages for offscreen rendering with EGL (Mesa); installed only where they are missing and apt-get exists,
# as root or with password-less sudo; otherwise a warning names them (rendering alone needs them).
EGL_PACKAGES := libegl1 libopengl0 libgl1-mesa-dri
system-deps:
	@if ! ldconfig -p | grep -q 'libEGL.so.1' || ! ldconfig -p | grep -q 'libOpenGL.so.0'; then \
	  if command -v apt-get >/dev/null && [ "$$(id -u)" = 0 ]; then SUDO=; \
	  elif command -v apt-get >/dev/null && sudo -n true 2>/dev/null; then SUDO=sudo; \
	  else SUDO=none; fi; \
	  if [ "$$SUDO" = none ]; then \
	    echo "warning: libEGL/libOpenGL not found and not installable here: install $(EGL_PACKAGES)," \
	         "or see environment.md for other MUJOCO_GL back-ends (videos need one)"; \
	  else echo "installing EGL/OpenGL libraries for offscreen MuJoCo rendering"; \
	    $$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq $(EGL_PACKAGES) >/dev/null; fi; \
	fi

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# torch first and exactly pinned (environment.md). TORCH_INDEX=auto takes a CPU build of 2.13.0 where pip finds
	# one (a local wheel), else PyTorch's CPU index: PyPI's own Linux wheel of torch is a multi-GB CUDA build.
	@if [ "$(TORCH_INDEX)" = auto ]; then \
	  if $(BIN)/pip install -q --dry-run --ignore-installed --report - torch==2.13.0 2>/dev/null \
	     | grep -q '"version": *"2.13.0+cpu"'; then \
	    echo "torch 2.13.0: the CPU build pip finds"; $(BIN)/pip install -q torch==2.13.0; \
	  else echo "torch 2.13.0: the CPU build from $(TORCH_CPU_INDEX)"; \
	    $(BIN)/pip install -q torch==2.13.0 --index-url $(TORCH_CPU_INDEX); fi; \
	elif [ "$(TORCH_INDEX)" = pypi ]; then $(BIN)/pip install -q torch==2.13.0; \
	else $(BIN)/pip install -q torch==2.13.0 --index-url $(TORCH_INDEX); fi
	$(BIN)/pip install -q -e '.[dev]'
	touch $(STAMP)

setup: system-deps $(STAMP)

# The suite runs in TEST_WORKERS processes (pytest-xdist), one per core up to four; TEST_WORKERS=0 runs it in this one.
TEST_WORKERS ?= $(shell n=$$(nproc 2>/dev/null || echo 1); [ $$n -gt 4 ] && n=4; echo $$n)
test: setup
	$(BIN)/python -m pytest -q --durations=25 -n $(TEST_WORKERS) --dist worksteal

# JupyterLab on the notebooks, in the project's environment. As root (most containers) it adds --allow-root, which
# jupyter otherwise demands. LAB_ARGS go to jupyter, e.g. LAB_ARGS='--ip=0.0.0.0 --no-browser' to reach it from
# outside a container (publish LAB_PORT there).
LAB_PORT ?= 8888
LAB_ARGS ?=
lab: setup
	@echo "JupyterLab on notebooks/: open the http://127.0.0.1:$(LAB_PORT)/lab?token=... address it prints below"
	@echo "(from another machine or outside a container: LAB_ARGS='--ip=0.0.0.0 --no-browser', then that host's address)"
	MUJOCO_GL=$${MUJOCO_GL:-egl} $(BIN)/jupyter lab notebooks/ --port=$(LAB_PORT) \
	  $$(if [ "$$(id -u)" = 0 ]; then echo --allow-root; fi) $(LAB_ARGS)

DEMO_NOTEBOOK ?= 03_tsac_mt10
demo: setup
	mkdir -p runs/demo
	$(BIN)/papermill notebooks/$(DEMO_NOTEBOOK).ipynb runs/demo/$(DEMO_NOTEBOOK).ipynb \
	  -p out_dir runs/demo/$(DEMO_NOTEBOOK) --cwd . $(DEMO_ARGS)
	@echo "executed notebook: runs/demo/$(DEMO_NOTEBOOK).ipynb"
	@echo "curves and video:  runs/demo/$(DEMO_NOTEBOOK)/curves.png, runs/demo/$(DEMO_NOTEBOOK)/rollout.mp4"

# The README's figures (docs/figures/) from the committed studies in data/results/.
figures: setup
	MUJOCO_GL=$${MUJOCO_GL:-egl} $(BIN)/python -m tsac_lite.experiments.figures

lint: setup
	$(BIN)/ruff check src tests benchmarks

# The environment and build files only: runs/ holds your runs and the default study folders, delete it by hand.
clean:
	rm -rf $(VENV) build src/tsac_lite.egg-info
