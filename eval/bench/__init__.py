"""``nomj bench *``: measurements printed side by side in one run, one module per command."""
