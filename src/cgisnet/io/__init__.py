"""The project's own formats, a leaf every other package may import (and which imports none).

- `errors`: the errors a user can fix (`FormatError` names the file, field and what was expected);
- `atomic`, `atomic_folder`: writes that never leave a half-written file or folder;
- `jsonio`, `hashing`: deterministic JSON artifacts, stable hashes and seeds;
- `ply`, `cloud`, `labels`: the one PLY reader/writer, the keyframe cloud type, its label set;
- `layout`: where everything lives in a build folder and a run folder;
- `artifacts`: typed readers of every build artifact (manifest, per-scan records, tuples, ground
  truth);
- `config`: the strict loader of typed configs, `--set` overrides and their command-line options.
"""
