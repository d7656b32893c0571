"""Example slave drivers: what a real robot's ros2_control driver looks like to the rig
(``docs/real-slave.md``)."""
