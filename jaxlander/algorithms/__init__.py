"""Algorithm families behind one protocol: `protocol.Algorithm` (what the runtime calls),
`registry` (names -> families), and one module per family (`dqn`, ...). Outside this package only
`protocol` and `registry` are imported (tests/layers.py)."""
