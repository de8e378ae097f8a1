# Creates .venv with Python >= 3.12 and installs the project editable with its test and ros2 extras.
PYTHON ?= $(shell command -v python3.12 || (command -v pyenv >/dev/null && PYENV_VERSION=3.12.1 pyenv which python 2>/dev/null) || command -v python3.13)
VENV := .venv
STAMP := $(VENV)/.installed

.PHONY: venv demo demo-study study test test-quick bench clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	@if [ -z "$(PYTHON)" ]; then echo "error: no Python 3.12+ interpreter found (tried python3.12, 'pyenv which python' with PYENV_VERSION=3.12.1, python3.13). Install Python 3.12 or pass PYTHON=/path/to/python3.12." >&2; exit 1; fi
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 12) else 1)' || { echo "error: $(PYTHON) is not Python >= 3.12 (lerobot 0.6.1 requires it)" >&2; exit 1; }
	@# Debian's ffmpeg lets torchcodec load (otherwise LeRobot falls back to PyAV after a long warning).
	@command -v ffmpeg >/dev/null || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null && (apt-get update -qq && apt-get install -y -qq --no-install-recommends ffmpeg >/dev/null) || echo "note: ffmpeg not installed; LeRobot will decode with PyAV"; }
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install -q --upgrade pip
	$(VENV)/bin/pip install -e '.[test,ros2]'
	touch $(STAMP)

# The committed backbone driving, a short SAFER-Nav fine-tune from it, the two on box corridors:
# outputs/demo/report/report.md with pictures and an MP4.
demo: venv
	bash scripts/demo.sh

# The simulator study at toy scale (a pipeline check; its numbers are not results).
demo-study: venv
	bash scripts/demo_study.sh

study: venv
	HF_HUB_OFFLINE=1 $(VENV)/bin/safernav-sim study --scale full --out results/sim_study --work outputs/sim_study

test: venv
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	HF_HUB_OFFLINE=1 $(VENV)/bin/python -m pytest -q

# The development loop: ruff and every test not marked slow (no lerobot-train / lerobot-eval launches,
# no long training or export); `make test` (CI) runs all of them.
test-quick: venv
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	HF_HUB_OFFLINE=1 $(VENV)/bin/python -m pytest -q -m "not slow"

bench: venv
	$(VENV)/bin/python bench/bench_policy.py

clean:
	rm -rf $(VENV)
