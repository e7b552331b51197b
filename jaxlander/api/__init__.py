"""The façade: `train`, `resume`, `load_policy`, training videos and figures, over the runtime.

The public names are re-exported by `jaxlander` itself (`jaxlander.train`, ...)."""
