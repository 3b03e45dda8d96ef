"""Aerial station: hierarchical CBF-QP safety filter, feedback wrench, gRITE-style controller, allocation."""
