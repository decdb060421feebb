"""How descriptors are compared and judged: nearest-neighbour search, Recall@N and precision-recall, and
the block-bootstrap statistics that resample queries in blocks along a route."""
