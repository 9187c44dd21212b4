"""``nomj reproduce``: the paper's experiments regenerated, their claims beside nomj's numbers."""
