"""MJCF models of hydrocascade (installed as the package data ``hydrocascade.models``)."""
