"""Querying a saved place database: `PlaceRecognizer` (a describer and a database, from a
`--method` and a folder) and what `cgisnet query` looks up (`queries`)."""
