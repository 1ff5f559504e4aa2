# Two commands do all the set-up on a fresh machine:
#   make reproduce   create .venv, install, run the paper's study on built-in defaults
#   make test        create .venv if missing, install, run the whole test suite
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
ROS_PACKAGES := python3-rospy python3-rosmaster python3-rosbag python3-std-msgs \
                python3-geometry-msgs python3-nav-msgs python3-sensor-msgs
SITE = $(shell $(BIN)/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')

.PHONY: install ros-system test reproduce bench clean

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

# ROS 1 from Debian's packages (used by the ROS nodes and their tests). Appending Debian's
# dist-packages to the venv's path (a .pth file) makes rospy importable without shadowing
# the venv's own packages.
ros-system: $(STAMP)
	@missing=0; for m in rospy rosmaster rosbag std_msgs geometry_msgs nav_msgs sensor_msgs; do \
	  test -d /usr/lib/python3/dist-packages/$$m || missing=1; done; \
	if [ $$missing = 1 ]; then \
	  if command -v apt-get >/dev/null && [ "$$(id -u)" = 0 ]; then \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
	      --no-install-recommends $(ROS_PACKAGES) >/dev/null; \
	  else echo "ROS 1 is not installed; as root run: apt-get install $(ROS_PACKAGES)"; fi; \
	fi
	@if test -d /usr/lib/python3/dist-packages; then \
	  echo 'import sys; sys.path.append("/usr/lib/python3/dist-packages")' > $(SITE)/zz_debian_ros.pth; fi

test: $(STAMP) ros-system
	$(BIN)/python -m pytest -q

reproduce: $(STAMP)
	$(BIN)/c3d reproduce

bench: $(STAMP)
	$(BIN)/c3d bench all --json

clean:
	rm -rf $(VENV) build *.egg-info
