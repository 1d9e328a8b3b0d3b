"""One APIRouter per concern; handlers stay thin (typed models in, typed models out;
the work happens in the runtime).

Rule: no router imports another (an import-linter independence contract); what they
share lives in ``csm_console.app.deps`` and ``csm_console.app.schemas``.
"""
