"""One APIRouter per concern; handlers stay thin (typed models in, typed models out;
the work happens in the runtime)."""
