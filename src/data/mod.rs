//! KITTI / SemanticKITTI / SSCBench-KITTI-360 readers and writers (SPEC §6).
