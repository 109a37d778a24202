"""Sensor profiles: which sensors a synthetic drive is recorded with, and where they sit.

A real map holds only what its sensor saw, so a drive is scanned by its recipe's profile and its block maps
accumulate what that profile wrote: ``kitti360`` writes the Velodyne scans and the pushbroom sweeps that
``gdm_blocks`` fuses as KITTI-360 fuses its SICK scanner; ``os1_64`` writes a 64-beam roof LiDAR alone (no
pushbroom folder, so the blocks hold its scans only), whose +-16.6 degree field of view sees a facade 10 m away
only up to about 3 m above the sensor.

Every profile shares the world's calibration (one ``calibration/`` and ``ground_offset`` per root): scans are
written in the calibrated Velodyne frame, 1.73 m above the road. A sensor mounted higher is cast from
``mount_height`` and its points are shifted into that frame (a lever arm along z, as the real SICK points are
expressed in the Velodyne's frame), so ranges measured from the frame's origin are off by the lever arm
(0.17 m for ``os1_64``, nothing against the 3-80 m range window of the blocks).
"""
from __future__ import annotations

from dataclasses import dataclass

from gdm_ros.datasets.synth.lidar import LidarModel, PushbroomModel


@dataclass(frozen=True)
class SensorProfile:
    """One sensor rig.

    Attributes:
        name: the profile's name (key of :data:`PROFILES`).
        lidar: the spinning LiDAR.
        pushbroom: the pushbroom line scanner, None: none.
        mount_height: height of the spinning LiDAR above the road [m].
    """

    name: str
    lidar: LidarModel
    pushbroom: PushbroomModel | None
    mount_height: float = 1.73


#: The profiles. ``os1_64``: an Ouster OS1-64-like unit (64 beams over +-16.6 degrees, 120 m range, 3 cm
#: noise); the azimuth step is the Velodyne's 0.6 degrees (the real 1024 columns would cost 1.7x the rays for
#: block maps that keep 50,000 points anyway).
PROFILES: dict[str, SensorProfile] = {p.name: p for p in (
    SensorProfile('kitti360', LidarModel(), PushbroomModel(), 1.73),
    SensorProfile('os1_64', LidarModel(beams=64, azimuth_step_deg=0.6, max_range=120.0, min_range=0.5,
                                       range_noise=0.03, fov_deg=(16.6, -16.6)), None, 1.9),
)}

#: The profile of every training drive; the others are held out (tested).
TRAIN_PROFILE = 'kitti360'
