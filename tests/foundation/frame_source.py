"""A test service: publishes small RGB-D frames at a fixed rate (used by launcher tests)."""

import sys
import time
from dataclasses import dataclass

import numpy as np

from resem3d import config as cfg
from resem3d.proto import common_pb2, keys, sensors_pb2
from resem3d.runtime import Service, run


@dataclass(kw_only=True)
class FrameSourceConfig:
    rate_hz: float = 20.0
    width: int = 64
    height: int = 48

    def __post_init__(self):
        cfg.check(self.rate_hz > 0, "frame_source", "rate_hz", self.rate_hz, "a positive rate")


class FrameSource(Service):
    name = "frame_source"
    Config = FrameSourceConfig

    def start(self):
        self.pub = self.bus.publisher(keys.rgbd("test", "cam"), sensors_pb2.RgbdFrame)
        self.seq = 0

    def tick(self):
        c = self.config
        color = np.full((c.height, c.width, 3), self.seq % 255, np.uint8)
        depth = np.full((c.height, c.width), 1000, np.uint16)
        self.pub.put(sensors_pb2.RgbdFrame(
            header=common_pb2.Header(seq=self.seq, wall_time_ns=time.time_ns()), camera="cam",
            color=common_pb2.Image(width=c.width, height=c.height, encoding=common_pb2.RGB8,
                                   step=3 * c.width, data=color.tobytes()),
            depth=common_pb2.Image(width=c.width, height=c.height, encoding=common_pb2.DEPTH_U16_MM,
                                   step=2 * c.width, data=depth.tobytes())))
        self.seq += 1
        return 1.0 / c.rate_hz


if __name__ == "__main__":
    sys.exit(run(FrameSource))
