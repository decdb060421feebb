"""The configuration: params.yaml's schema and loading (`params`), and the `caevpr config` command that switches
the pipeline to a ready configuration (`command`)."""
