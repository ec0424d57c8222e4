// Retargeting of suitlink's 23 segments onto any rig, whatever its bind pose and whichever
// optional bones it lacks. Uses only Quaternion, Vector3, Transform and HumanBodyBones, so the
// tests run it under Mono against a stand-in of those types (tests/unity).
//
// The datagram's rotations are parent-relative, in Unity's axes, and the identity everywhere
// when the subject stands in the N-pose facing forward (docs/outputs.md). Their product down
// the segment tree is each segment's rotation away from that N-pose, in the world. Each bone
// keeps the world rotation it would have with the avatar standing in the N-pose ("rest"),
// captured from its bind pose (rotating a T-pose's arms down to the N-pose's), and is driven to
//
//     bone.rotation = avatarRoot.rotation · segment's rotation from the N-pose · rest
//
// World rotations, not local ones: a bone the rig lacks (UpperChest, the shoulders) is skipped
// and its children still point where the body's segments point, its rotation folded into
// theirs; and the bind pose's own bone frames (FBX rigs rarely have identity bind rotations)
// never enter the motion.
using UnityEngine;

namespace Suitlink
{
    public enum RestPose { NPose, TPose }

    public sealed class PoseRetargeter
    {
        /// Parent of each segment in datagram order (−1: the root).
        public static readonly int[] Parents = {
            -1, 0, 1, 2, 3, 4, 5, 4, 7, 8, 9, 4, 11, 12, 13, 0, 15, 16, 17, 0, 19, 20, 21,
        };

        /// The humanoid bone of each segment (L5 has none).
        public static readonly HumanBodyBones?[] Humanoid = {
            HumanBodyBones.Hips, null, HumanBodyBones.Spine, HumanBodyBones.Chest,
            HumanBodyBones.UpperChest, HumanBodyBones.Neck, HumanBodyBones.Head,
            HumanBodyBones.RightShoulder, HumanBodyBones.RightUpperArm, HumanBodyBones.RightLowerArm,
            HumanBodyBones.RightHand, HumanBodyBones.LeftShoulder, HumanBodyBones.LeftUpperArm,
            HumanBodyBones.LeftLowerArm, HumanBodyBones.LeftHand, HumanBodyBones.RightUpperLeg,
            HumanBodyBones.RightLowerLeg, HumanBodyBones.RightFoot, HumanBodyBones.RightToes,
            HumanBodyBones.LeftUpperLeg, HumanBodyBones.LeftLowerLeg, HumanBodyBones.LeftFoot,
            HumanBodyBones.LeftToes,
        };

        const int Count = 23;
        readonly Transform avatarRoot;
        readonly Transform[] bones;
        readonly Quaternion[] rest = new Quaternion[Count];
        readonly Quaternion[] global = new Quaternion[Count];
        Vector3 hipsRest;

        /// The subject's pelvis height in metres (0.53 of body height: suitlink's body model); the
        /// root position is scaled by the avatar's hips height over it, so a small avatar takes
        /// small steps.
        public float SubjectPelvisHeightM = 0.53f * 1.75f;
        public bool HasRest { get; private set; }

        /// ``bones``: 23 entries in datagram order, null where the rig has no bone.
        public PoseRetargeter(Transform avatarRoot, Transform[] bones)
        {
            if (bones == null || bones.Length != Count)
                throw new System.ArgumentException($"expected {Count} bones (null for a missing one)");
            this.avatarRoot = avatarRoot;
            this.bones = bones;
        }

        static bool IsArm(int i, out float towardsDown)
        {
            // right arm: upper arm, forearm, hand (8..10); left: 12..14. A T-pose's right arm
            // points along +x: −90° about forward takes it down; the left arm's +90°.
            towardsDown = i >= 8 && i <= 10 ? -90f : i >= 12 && i <= 14 ? 90f : 0f;
            return towardsDown != 0f;
        }

        /// Record the rest rotations from the rig as it stands now: its bind pose, in the
        /// N-pose (arms down) or the T-pose (arms out, as VRM models rest).
        public void CaptureRest(RestPose pose)
        {
            var toRoot = Quaternion.Inverse(avatarRoot.rotation);
            for (int i = 0; i < Count; i++)
            {
                if (bones[i] == null) continue;
                var r = toRoot * bones[i].rotation;
                if (pose == RestPose.TPose && IsArm(i, out float down))
                    r = Quaternion.AngleAxis(down, Vector3.forward) * r;
                rest[i] = r;
            }
            if (bones[0] != null) hipsRest = avatarRoot.InverseTransformPoint(bones[0].position);
            HasRest = true;
        }

        /// Drive the bones to one datagram's pose. ``follow`` (0..1] is the fraction of the way
        /// from the current pose to the new one (1: all of it, no smoothing).
        public void Apply(float[] rotationsXyzw, float[] root, bool moveRoot, float follow = 1f)
        {
            if (!HasRest) CaptureRest(RestPose.NPose);
            for (int i = 0; i < Count; i++)
            {
                var l = new Quaternion(rotationsXyzw[4 * i], rotationsXyzw[4 * i + 1],
                                       rotationsXyzw[4 * i + 2], rotationsXyzw[4 * i + 3]);
                global[i] = Parents[i] < 0 ? l : global[Parents[i]] * l;
            }
            // parents first (the datagram's order), so each bone's world rotation is final
            for (int i = 0; i < Count; i++)
            {
                if (bones[i] == null) continue;
                var target = avatarRoot.rotation * global[i] * rest[i];
                bones[i].rotation = follow >= 1f ? target : Quaternion.Slerp(bones[i].rotation, target, follow);
            }
            if (moveRoot && bones[0] != null)
            {
                float scale = hipsRest.y / Mathf.Max(SubjectPelvisHeightM, 0.1f);
                bones[0].position = avatarRoot.TransformPoint(new Vector3(
                    hipsRest.x + root[0] * scale, root[1] * scale, hipsRest.z + root[2] * scale));
            }
        }
    }
}
