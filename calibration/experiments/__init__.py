"""What runs studies: one cell (train → evaluate → plan → post-hoc rows → record), the stages
of ``make reproduce``, and the results record that outlives the machine."""
