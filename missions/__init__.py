"""Bundled missions and obstacles (shipped as the package data ``mavguide.missions``)."""
