# sq2img: `make demo` sets everything up and runs the main job on a bundled example;
# `make test` sets everything up and runs the test suite. Both work on a fresh Debian machine.
VENV ?= .venv
PY := $(VENV)/bin/python
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
GL_PACKAGES := libosmesa6 libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1
# the app's browser test drives Debian's chromium through its driver (selenium)
BROWSER_PACKAGES := chromium chromium-driver
DEMO_OUT ?= out/demo

.PHONY: setup system-deps test demo lint clean

system-deps:
	@missing=$$(for p in $(GL_PACKAGES) $(BROWSER_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	python3 -m venv --help >/dev/null 2>&1 || missing="$$missing python3-venv"; \
	if [ -n "$$missing" ]; then \
		echo "installing system packages:$$missing"; \
		$(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq $$missing; \
	fi

# torch first, pinned: it takes the CPU wheel from local disk instead of a multi-GB CUDA build.
# The ray extra too: its tests (one local 2-CPU Ray for the module) add about 2 minutes on 2 busy cores;
# the lora extra (peft) for --lora and its tests; the app extra (Gradio) for the app and its tests.
# PyOpenGL 3.1.10 after pyrender, which pins 3.1.0 (broken with OSMesa); pip warns, that is expected.
$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[test,ray,lora,app]'
	$(PY) -m pip install -q PyOpenGL==3.1.10
	touch $@

setup: system-deps $(VENV)/.installed

test: setup
	HF_HUB_OFFLINE=1 $(PY) -m pytest -q

demo: setup
	$(VENV)/bin/sq2img render examples/living_room.sq.json --prompt "modern living room" --all-cameras -o $(DEMO_OUT)

lint: setup
	$(VENV)/bin/ruff check sq2img tests benchmarks
	$(VENV)/bin/mypy

clean:
	rm -rf $(VENV) out .pytest_cache
