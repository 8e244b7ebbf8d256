"""Recipes behind the figures and scenarios: the Fig. 2b spectrum, the coupled-tissue scenarios."""
