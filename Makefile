# sq2img: `make demo` sets everything up and runs the main job on a bundled example (without the
# weights and offline: the depth and control images, then what to do); `make demo-offline` runs it
# on the tiny random demo model (draws noise); `make test` sets everything up and runs the test suite.
# All work on a fresh Debian machine.
VENV ?= .venv
PY := $(VENV)/bin/python
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
GL_PACKAGES := libosmesa6 libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1
# the app's browser test drives Debian's chromium through its driver (selenium)
BROWSER_PACKAGES := chromium chromium-driver
DEMO_OUT ?= out/demo
DEMO_MODEL ?= out/demo-model
DEMO_SCENE := examples/living_room.sq.json
# apt waits up to 2 minutes for another apt/dpkg run (a shared machine) instead of failing at once
APT := $(SUDO) apt-get -o DPkg::Lock::Timeout=120

.PHONY: setup system-deps test demo demo-offline lint clean

system-deps:
	@missing=$$(for p in $(GL_PACKAGES) $(BROWSER_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	python3 -m venv --help >/dev/null 2>&1 || missing="$$missing python3-venv"; \
	if [ -n "$$missing" ]; then \
		echo "installing system packages:$$missing"; \
		$(APT) update -qq && DEBIAN_FRONTEND=noninteractive $(APT) install -y -qq $$missing; \
	fi

# torch first, pinned: it takes the CPU wheel from local disk instead of a multi-GB CUDA build.
# The ray extra too: its tests (one local 2-CPU Ray for the module) add about 2 minutes on 2 busy cores;
# the lora extra (peft) for --lora and its tests; the app extra (Gradio) for the app and its tests.
# PyOpenGL 3.1.10 after pyrender, which pins 3.1.0 (broken with OSMesa); pip warns, that is expected.
$(VENV)/.installed: pyproject.toml
	@echo "pip: creating the virtualenv $(VENV)"
	python3 -m venv $(VENV)
	@echo "pip: upgrading pip"
	$(PY) -m pip install -q --upgrade pip
	@echo "pip: installing torch 2.13.0 (CPU wheel; the largest download, a few minutes)"
	$(PY) -m pip install -q torch==2.13.0
	@echo "pip: installing sq2img with diffusers, transformers, pyrender, Ray, peft, Gradio and the test tools"
	$(PY) -m pip install -q -e '.[test,ray,lora,app]'
	@echo "pip: installing Blender's Python module (bpy 4.2, a 0.5 GB download; tests/test_blender.py opens the GLB export in it)"
	$(PY) -m pip install -q -e '.[blender]'
	@echo "pip: pinning PyOpenGL 3.1.10 (pyrender's 3.1.0 is broken with OSMesa; pip's warning is expected)"
	$(PY) -m pip install -q PyOpenGL==3.1.10
	touch $@

setup: system-deps $(VENV)/.installed

test: setup
	HF_HUB_OFFLINE=1 $(PY) -m pytest -q

# Without the weights and the Hub, render stops before writing anything (exit 2, "not in the Hugging
# Face cache"); the depth and control images are written first by `sq2img depth`, then the way on.
demo: setup
	$(VENV)/bin/sq2img depth $(DEMO_SCENE) --all-cameras -o $(DEMO_OUT)
	@$(VENV)/bin/sq2img render $(DEMO_SCENE) --prompt "modern living room" --all-cameras -o $(DEMO_OUT) \
		--overwrite 2>$(DEMO_OUT)/render.err; status=$$?; cat $(DEMO_OUT)/render.err >&2; \
	if [ $$status = 0 ]; then echo "demo: wrote the images, depth and control images of every camera to $(DEMO_OUT)"; \
	elif grep -q "not in the Hugging Face cache" $(DEMO_OUT)/render.err; then \
		echo "demo: wrote the depth and control images of every camera to $(DEMO_OUT)"; \
		echo "demo: no image was drawn: the model weights are not on this machine and the Hub cannot be reached"; \
		echo "demo: two ways on: run 'make demo' again once online (the weights download once, several GB),"; \
		echo "demo: or 'make demo-offline' (sq2img demo-model: a tiny random model that draws noise, to try every command)"; \
	else exit $$status; fi; rm -f $(DEMO_OUT)/render.err

# The same render on the tiny random demo model (sq2img demo-model): every image is noise.
demo-offline: setup
	$(VENV)/bin/sq2img demo-model $(DEMO_MODEL)
	$(VENV)/bin/sq2img render $(DEMO_SCENE) --prompt "modern living room" --all-cameras -o $(DEMO_OUT)-offline \
		--model $(DEMO_MODEL)/model --controlnet $(DEMO_MODEL)/controlnet --size 64x64 --steps 2 --overwrite
	@echo "demo-offline: wrote noise images (the demo model's weights are random) and control images to $(DEMO_OUT)-offline"

lint: setup
	$(VENV)/bin/ruff check sq2img tests benchmarks
	$(VENV)/bin/mypy

clean:
	rm -rf $(VENV) out .pytest_cache
