# One-command set-up: every target creates .venv itself (pinned versions) on first use and
# reuses it afterwards; a change to the pins, the packaging files, this Makefile or the BLASFEO pin
# (uav_landing/nmpc/blasfeo.py) updates it.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
PYTEST_ARGS ?=

.PHONY: venv test demo demo-sim clean-venv

venv: $(STAMP)

$(STAMP): requirements.txt constraints.txt setup.py setup.cfg package.xml resource/uav_landing Makefile uav_landing/nmpc/blasfeo.py $(wildcard launch/*.launch.py)
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade-strategy only-if-needed -r requirements.txt -c constraints.txt
	$(PY) -m pip install --quiet --no-deps --no-build-isolation -e .
	@# setup.cfg puts executables in lib/uav_landing, where `ros2 run` looks; link them
	@# into the venv's bin/ too, so that they are on PATH once the venv is active.
	@for exe in $(VENV)/lib/uav_landing/*; do ln -sf "../lib/uav_landing/$${exe##*/}" $(VENV)/bin/; done
	@# What colcon installs for ros2 run and ros2 launch, for the editable install: the ament index
	@# marker and share/uav_landing, linked to this checkout so that edits take effect; and a line
	@# in bin/activate that puts the venv on AMENT_PREFIX_PATH.
	@mkdir -p $(VENV)/share/ament_index/resource_index/packages $(VENV)/share/uav_landing
	@cp resource/uav_landing $(VENV)/share/ament_index/resource_index/packages/uav_landing
	@for f in package.xml config; do ln -sfn "$(CURDIR)/$$f" $(VENV)/share/uav_landing/$$f; done
	@# file by file: ros2 launch looks for launch files without following directory links
	@rm -rf $(VENV)/share/uav_landing/launch && mkdir -p $(VENV)/share/uav_landing/launch
	@for f in launch/*.launch.py; do ln -sf "$(CURDIR)/$$f" $(VENV)/share/uav_landing/launch/; done
	@grep -q AMENT_PREFIX_PATH $(VENV)/bin/activate || printf '%s\n' \
	  '# uav_landing (make venv): ros2 run and ros2 launch find the packages of this venv' \
	  'case ":$${AMENT_PREFIX_PATH:-}:" in *":$$VIRTUAL_ENV:"*) ;; *) export AMENT_PREFIX_PATH="$$VIRTUAL_ENV$${AMENT_PREFIX_PATH:+:$$AMENT_PREFIX_PATH}" ;; esac' \
	  >> $(VENV)/bin/activate
	@# fatrop's linear algebra: BLASFEO's AVX2 build where the CPU runs it, in place of the wheel's
	@# portable one (uav_landing/nmpc/blasfeo.py); if that fails, casadi's build stays and works.
	-$(PY) -m uav_landing.nmpc.blasfeo --install
	@touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest $(PYTEST_ARGS)

clean-venv:
	rm -rf $(VENV)

# The main job: the paper's landing (Section IV) through the whole ROS 2 node graph (rendered
# camera, marker detector, both UKFs, NMPC, bridge, simulated plant), launch-free: its summary,
# a rosbag2 bag of the flight and its report (figures like the paper's, summary.md) under
# runs/demo/. The first run compiles the NMPC (90 s to 5.5 min on two cores).
demo: $(STAMP)
	@rm -rf runs/demo/bag runs/demo/report
	@# The report is written whatever the outcome; the exit code still says whether it landed.
	$(VENV)/bin/uav-landing-stack --scenario config/scenarios/paper.yaml --out runs/demo \
	  --json runs/demo/paper_graph.json; status=$$?; \
	  echo "report: runs/demo/report/summary.md (figures beside it); replay: $(VENV)/bin/uav-landing-replay runs/demo/bag"; \
	  exit $$status

# The same scenario with perfect state feedback, without ROS, and its figure.
demo-sim: $(STAMP)
	@mkdir -p runs/demo
	$(VENV)/bin/uav-landing-sim --scenario config/scenarios/paper.yaml \
	  --json runs/demo/paper.json --plot runs/demo/paper.png
	@echo "report: runs/demo/paper.json and runs/demo/paper.png"
