"""One APIRouter per concern (DESIGN.md rule 6)."""
