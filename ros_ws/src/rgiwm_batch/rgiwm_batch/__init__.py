"""rgiwm_batch: plant and controllers in one process, vectorised over parameter sets."""

__all__ = ["closed_loop", "sweep"]
