"""Experiments across houses, seeds and methods: aggregation (IQM, stratified bootstrap
confidence intervals, probability of improvement) and reports."""

from eal.experiments.aggregate import (
    interquartile_mean,
    probability_of_improvement,
    stratified_bootstrap_ci,
)

__all__ = ["interquartile_mean", "probability_of_improvement", "stratified_bootstrap_ci"]
