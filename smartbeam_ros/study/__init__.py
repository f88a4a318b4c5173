"""Studies: a matrix of runs (controllers x disturbances), recorded, analysed and reported.

Modules, one concern each: ``spec`` (the study file schema, presets, one
RunConfig per run), ``runner`` (running every run through the application
layer, analysis, study.json and report.md), ``findings`` (per-run and
cross-run numbers), ``verdicts`` (the paper's two claims), ``report`` (all
prose: report.md and the explanations in study.json).
"""
from __future__ import annotations

from .findings import model_mismatch, spillover
from .runner import run_study
from .spec import (DEFAULT_OUT, DEFAULT_STUDY, FAILED, REPORT, STUDY_JSON, RunSpec, Study,
                   available_presets, available_studies, build_configs, find_study, load_study)
from .verdicts import evaluate_claims

__all__ = ['DEFAULT_OUT', 'DEFAULT_STUDY', 'FAILED', 'REPORT', 'STUDY_JSON', 'RunSpec', 'Study',
           'available_presets', 'available_studies', 'build_configs', 'evaluate_claims', 'find_study',
           'load_study', 'model_mismatch', 'run_study', 'spillover']
