"""The descriptor methods: one module per family (what it lists, fits, loads and computes, its label and colour),
found through `registry`, the one door the stages, the report and `caevpr describe` use."""
