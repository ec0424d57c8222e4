"""suitlink.formats — the file formats both the emulator and the host read or write: BVH
(:mod:`.bvh`), the raw capture (:mod:`.capture`) and the Euler CSV (:mod:`.csv`). They import
nothing of the project but fusion's rotation helpers."""
