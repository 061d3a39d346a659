"""What runs studies: one cell (train → evaluate → plan → post-hoc rows), its key, the stages of
``make reproduce``, and the results record that outlives the machine."""
