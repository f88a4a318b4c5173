# Two commands do the whole set-up (README, Quick start):
#   make study   the paper's six runs through the ROS 2 graph, bags and report in $(STUDY_OUT)
#   make test    the test suite (what .ci/run runs)
# Both create or refresh .venv from the pinned requirements; a second call installs nothing.

PYTHON ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.smartbeam-installed
STUDY ?= paper
STUDY_OUT ?= bags/study
STUDY_ARGS ?=

# Discovery stays on loopback for everything started from here (see README, multi-host use).
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST

.PHONY: venv test study bench clean-venv

venv: $(STAMP)

# The console scripts go to lib/smartbeam_ros (where ros2 run looks); smartbeam also
# belongs on PATH after `. .venv/bin/activate` (the symbolic link).
$(STAMP): requirements.txt constraints.txt setup.py setup.cfg package.xml
	test -x $(VPY) || $(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install --disable-pip-version-check -q -r requirements.txt -c constraints.txt > $(VENV)/install.log 2>&1 || (tail -20 $(VENV)/install.log; exit 1)
	$(VPY) -m pip install --disable-pip-version-check -q --no-deps --no-build-isolation -e . >> $(VENV)/install.log 2>&1 || (tail -20 $(VENV)/install.log; exit 1)
	ln -sf ../lib/smartbeam_ros/smartbeam $(VENV)/bin/smartbeam
	touch $(STAMP)

test: $(STAMP)
	$(VPY) -m pytest -q test

# --overwrite: a second `make study` rewrites the study it wrote before (and only that:
# a directory that is not a study's output is refused, nothing deleted).
study: $(STAMP)
	$(VPY) -m smartbeam_ros.cli study --study $(STUDY) --out $(STUDY_OUT) --overwrite $(STUDY_ARGS)

bench: $(STAMP)
	$(VPY) -m smartbeam_ros.cli bench

clean-venv:
	rm -rf $(VENV)
