"""Recipes behind the figures and scenarios: the coupled-tissue scenarios and the sweeps (the
Fig. 2b spectrum is library code, :mod:`jaxtissue.spectrum`)."""
