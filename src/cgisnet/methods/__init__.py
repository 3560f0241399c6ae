"""Every method the project trains or evaluates, each in one module or package, and the registry.

- `method`: what a method is to the rest of the project (`Method`, its Table I rows `PaperRow`).
- `registry`: every method by one name (`METHODS`), `get_method`, `load_describer(--method)`.
- The methods: `random` and `histogram` (references that learn nothing), `sift_bow` and
  `netvlad` (image baselines), `pointnetvlad`, `minkloc3d` and `dh3d` (point baselines, on the
  shared `point` task), and `cgisnet` (both stages of CGiS-Net).
"""
