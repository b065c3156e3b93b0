"""Where the ROS 2 launch description is: ``ros2 launch $(python -m sandswim_ros.launch_file) robot:=sim``.

The file itself (``sandswim_ros/launch/sandswim.launch.py``) imports ``launch``, which a system
ROS 2 install has and the PyPI wheels do not; this module only names it.
"""
from pathlib import Path

PATH = Path(__file__).with_name("launch") / "sandswim.launch.py"

if __name__ == "__main__":
    print(PATH)
