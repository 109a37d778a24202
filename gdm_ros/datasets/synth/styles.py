"""Street styles: what kind of street a stretch of a synthetic drive is.

A drive draws its styles from a mix (``DriveRecipe.styles``): every stretch of 300-900 m takes one style, and a
style is one small table of parameters (:class:`StreetStyle`, :data:`STYLES`). A style decides the road widths
and the side types the scene draws per segment (:data:`~gdm_ros.datasets.synth.placer.SIDE_TYPES`), and
overrides what the placer reads from a side type (setbacks, building and tree heights drawn per street, rows of
trees or none, gaps, parked cars or none); one-sided streets put a river, a park or a rail line on one side,
where nothing tall stands and no side street leaves. The style ``classic`` is the street of drives 00, I, II,
III, val and val2: a drive without a style mix is built from it, draw for draw.

Which styles train and which are held out is the business of the recipes (:mod:`.world`): no held-out style may
reach a training drive (tested).
"""
from __future__ import annotations

from dataclasses import dataclass, field

#: Side types where nothing tall stands (one-sided streets); no side street leaves on such a side.
ONE_SIDED_TYPES = ('river', 'park', 'rail')


@dataclass(frozen=True)
class StreetStyle:
    """One street style.

    Attributes:
        name: the style's name (key of :data:`STYLES`).
        side_weights: probability of each side type per segment and side.
        road_classes: (low, high) road half-width ranges [m] per side, one class drawn per segment.
        road_class_weights: their probabilities.
        width_clip: the half-width of a side stays within (low, high) [m].
        segment_length: range of street segment lengths [m].
        side_street_spacing: range of distances between side streets [m]; None: no side streets.
        one_sided: probability that a stretch is one-sided: one side (drawn) is of a type in
            ``one_sided_types`` for the whole stretch.
        one_sided_types: the side types of that side (drawn per stretch).
        median: (low, high) width of a planted median on the left [m], None: no median. The left half-width
            then holds the own carriageway (``road_classes``), the median and the opposite carriageway.
        opposite: (low, high) width of the opposite carriageway beyond a median [m].
        setback: (low, high) building setback behind the sidewalk [m], None: the side type's.
        street_height: (low, high) building height of a street [m], drawn per side and run of stations; the
            buildings of that street are 0.75-1.25 times it. None: the side type's per-building draw.
        tree_scale: (low, high) size factor of the trees of a street (crowns times it, trunks times its
            square root), drawn per side and run. None: the side type's sizes.
        street_trees_p: probability of a row of street trees, None: the side type's.
        garden_trees: density of trees in gardens and green land, None: the side type's.
        cars_p: probability of parked cars along a run, None: the side type's.
        gap_p: probability of a gap after each building, None: the side type's.
        gap: (low, high) gap length [m], None: the side type's.
        terrain: (low, high) terrain amplitude [m] beside the road, None: the side type's.
        hillside: the terrain rises on the left and falls on the right (a street along a slope) instead of a
            random sign per side.
    """

    name: str
    side_weights: dict = field(default_factory=lambda: {'urban': 0.43, 'residential': 0.27, 'avenue': 0.23,
                                                        'open': 0.03, 'green': 0.04})
    road_classes: tuple = ((3.0, 4.5), (4.5, 7.0), (7.0, 11.0), (10.0, 15.0))
    road_class_weights: tuple = (0.25, 0.45, 0.22, 0.08)
    width_clip: tuple[float, float] = (3.0, 15.0)
    segment_length: tuple[float, float] = (60.0, 250.0)
    side_street_spacing: tuple[float, float] | None = (80.0, 300.0)
    one_sided: float = 0.0
    one_sided_types: tuple[str, ...] = ()
    median: tuple[float, float] | None = None
    opposite: tuple[float, float] = (9.0, 11.0)
    setback: tuple[float, float] | None = None
    street_height: tuple[float, float] | None = None
    tree_scale: tuple[float, float] | None = None
    street_trees_p: float | None = None
    garden_trees: float | None = None
    cars_p: float | None = None
    gap_p: float | None = None
    gap: tuple[float, float] | None = None
    terrain: tuple[float, float] | None = None
    hillside: bool = False

    def spec(self, side_type: dict) -> dict:
        """A side type's table (:data:`~gdm_ros.datasets.synth.placer.SIDE_TYPES` entry) with this style's
        overrides (none on a one-sided type: a river bank stays bare); per-street draws (``street_height``,
        ``tree_scale``) are the placer's."""
        out = dict(side_type)
        if out.get('one_sided'):
            return out
        for key in ('setback', 'street_trees_p', 'garden_trees', 'cars_p', 'gap_p', 'gap', 'terrain'):
            value = getattr(self, key)
            if value is not None:
                out[key] = value
        return out


_URBAN = {'urban': 0.5, 'avenue': 0.3, 'residential': 0.2}
_SUBURB = {'residential': 0.6, 'green': 0.2, 'open': 0.2}

#: The styles. Widths are half-widths from the driven path to the road's edge on each side.
STYLES: dict[str, StreetStyle] = {s.name: s for s in (
    StreetStyle('classic'),
    # one lane between houses: 4-5 m of road, no room to park
    StreetStyle('lane', side_weights={'residential': 0.7, 'green': 0.2, 'urban': 0.1},
                road_classes=((2.0, 2.6),), road_class_weights=(1.0,), width_clip=(2.0, 3.0),
                setback=(1.0, 5.0), street_height=(6.0, 14.0), street_trees_p=0.4, cars_p=0.0),
    # six lanes with a planted median on the left: 25-40 m from facade to facade
    StreetStyle('boulevard', side_weights={'urban': 0.5, 'avenue': 0.5}, road_classes=((5.0, 7.0),),
                road_class_weights=(1.0,), width_clip=(4.0, 32.0), median=(2.0, 6.0), opposite=(9.0, 11.0),
                setback=(0.0, 4.0), street_height=(15.0, 40.0), street_trees_p=1.0, cars_p=0.5),
    StreetStyle('downtown', side_weights={'urban': 1.0}, road_classes=((4.5, 7.0), (7.0, 10.0)),
                road_class_weights=(0.6, 0.4), setback=(0.0, 2.0), street_height=(20.0, 45.0),
                street_trees_p=0.2, cars_p=0.8, gap_p=0.03),
    StreetStyle('suburb', side_weights=_SUBURB, road_classes=((3.0, 4.5), (4.5, 6.0)),
                road_class_weights=(0.5, 0.5), setback=(5.0, 15.0), street_height=(5.0, 10.0),
                tree_scale=(0.7, 1.3), cars_p=0.3, gap_p=0.4, gap=(4.0, 15.0)),
    StreetStyle('riverside', side_weights=_URBAN, one_sided=1.0, one_sided_types=('river',),
                road_classes=((4.5, 7.0),), road_class_weights=(1.0,), street_height=(12.0, 30.0)),
    # held out of training (validation)
    StreetStyle('parkside', side_weights=_SUBURB, one_sided=1.0, one_sided_types=('park',),
                road_classes=((3.5, 6.0),), road_class_weights=(1.0,), setback=(3.0, 12.0),
                street_height=(8.0, 20.0), tree_scale=(0.8, 1.4)),
    StreetStyle('hillside', side_weights={'residential': 0.6, 'green': 0.4}, road_classes=((3.0, 5.0),),
                road_class_weights=(1.0,), terrain=(2.0, 6.0), hillside=True, setback=(2.0, 10.0),
                street_height=(6.0, 14.0), cars_p=0.2),
    StreetStyle('wide_setback', side_weights={'open': 0.4, 'urban': 0.3, 'residential': 0.3},
                road_classes=((4.5, 7.0), (7.0, 11.0)), road_class_weights=(0.5, 0.5), setback=(10.0, 30.0),
                street_height=(8.0, 30.0), street_trees_p=0.5),
    # held out of training and validation (test IV)
    StreetStyle('railside', side_weights=_URBAN, one_sided=1.0, one_sided_types=('rail',),
                road_classes=((3.5, 6.0),), road_class_weights=(1.0,), setback=(0.5, 6.0),
                street_height=(10.0, 25.0), street_trees_p=0.3),
    StreetStyle('industrial', side_weights={'open': 0.6, 'urban': 0.2, 'green': 0.2},
                road_classes=((5.0, 8.0), (8.0, 12.0)), road_class_weights=(0.6, 0.4), setback=(5.0, 20.0),
                street_height=(6.0, 14.0), street_trees_p=0.0, cars_p=0.1, gap_p=0.5, gap=(8.0, 30.0),
                side_street_spacing=(150.0, 400.0)),
    StreetStyle('bare', side_weights={'urban': 0.4, 'residential': 0.3, 'open': 0.3},
                road_classes=((3.0, 5.0), (5.0, 8.0)), road_class_weights=(0.5, 0.5), street_trees_p=0.0,
                garden_trees=0.0, cars_p=0.0, gap_p=0.3, gap=(5.0, 20.0), side_street_spacing=None),
)}

#: Length of a stretch of one style [m] (drawn per stretch).
STRETCH_LENGTH = (300.0, 900.0)

#: The styles of each split: training draws only from TRAIN_STYLES (tested); validation and test IV hold out
#: their own styles.
TRAIN_STYLES = ('classic', 'lane', 'boulevard', 'downtown', 'suburb', 'riverside')
VALIDATION_STYLES = ('parkside', 'hillside', 'wide_setback')
TEST_STYLES = ('railside', 'industrial', 'bare')
