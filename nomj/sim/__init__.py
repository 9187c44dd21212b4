"""The MuJoCo side of nomj: scenes, physics parameters, plan tracking, episodes, sensing."""
