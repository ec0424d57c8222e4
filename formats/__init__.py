"""suitlink.formats — the file formats both the emulator and the host read or write: BVH
(:mod:`.bvh`) and the raw capture (:mod:`.capture`). They import nothing of the project but
fusion's quaternion helpers."""
