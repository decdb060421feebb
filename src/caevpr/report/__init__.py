"""What the report stage makes from saved results: tables, figures, the paper's claims checked, the run's
summary, its differences from the paper, and the landing page."""
