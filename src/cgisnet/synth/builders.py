"""Every object builder by name (the names room templates use)."""

from __future__ import annotations

from collections.abc import Callable

from cgisnet.synth import furniture as f
from cgisnet.synth import storage as s
from cgisnet.synth import walls as w
from cgisnet.synth.furniture import Groups

BUILDERS: dict[str, Callable[..., Groups]] = {
    b.__name__: b
    for b in (
        f.table, f.coffee_table, f.dining_table, f.desk, f.chair, f.office_chair, f.stool,
        f.couch, f.armchair, f.bed, s.cabinet, s.file_cabinet, s.nightstand, s.dresser,
        s.wardrobe, s.tv_stand, s.fridge, s.trash_can, s.cardboard_box, s.bookshelf,
        s.counter_run, s.toilet, s.vanity, s.bathtub, s.floor_lamp, s.table_lamp, s.monitor,
        s.pillow, s.ceiling_light,
    )
}  # fmt: skip
"""Floor and surface furniture by name."""

WALL_BUILDERS: dict[str, Callable[..., Groups]] = {
    b.__name__: b
    for b in (w.door, w.window, w.picture, w.curtain, w.radiator, w.mirror, w.towel, w.whiteboard)
}
"""Wall-mounted things by name."""
