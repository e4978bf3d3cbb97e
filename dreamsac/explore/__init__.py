"""Unsupervised exploration (paper §3.3): the reward models (`models`), one stream per
intrinsic reward (`streams`) and the behaviour that learns from them (`behavior`)."""

from dreamsac.explore.behavior import IntrinsicBehavior, intrinsic_behavior
from dreamsac.explore.models import (
    ICM, RND, EnsembleLayerNorm, EnsembleLinear, Plan2Explore, RunningStd, SymmetryCuriosity, slots_from_feat,
)
from dreamsac.explore.streams import (
    EXPLORATIONS, STREAMS, ICMStream, Plan2ExploreStream, RNDStream, Stream, SymmetryStream, anneal_weight,
    build_stream, combine,
)

__all__ = ["EXPLORATIONS", "ICM", "RND", "STREAMS", "EnsembleLayerNorm", "EnsembleLinear", "ICMStream",
           "IntrinsicBehavior", "Plan2Explore", "Plan2ExploreStream", "RNDStream", "RunningStd", "Stream",
           "SymmetryCuriosity", "SymmetryStream", "anneal_weight", "build_stream", "combine", "intrinsic_behavior",
           "slots_from_feat"]
