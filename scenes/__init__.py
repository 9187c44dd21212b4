"""MJCF assets of nomj (shipped as ``nomj.scenes``): ``arena.xml`` includes ``robot.xml``."""
