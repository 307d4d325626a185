"""Optimisation-based tuning: specifications, goals, exact derivatives and the NLP."""
