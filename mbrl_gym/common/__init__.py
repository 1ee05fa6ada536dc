"""Building blocks shared by every layer of mbrl_gym (no imports from the other subpackages)."""
