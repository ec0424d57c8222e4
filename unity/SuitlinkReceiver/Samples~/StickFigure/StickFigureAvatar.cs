// A stick figure for trying the receiver without an avatar: builds a humanoid hierarchy of
// bones (suitlink's N-pose proportions, scaled to `height`) with a capsule on each, binds the
// receiver to it and lets the daemon drive it. Open the sample's scene, press Play, and run
// `suitlink demo` or `suitlink host URL --udp 127.0.0.1:9750`.
using UnityEngine;

namespace Suitlink.Samples
{
    public class StickFigureAvatar : MonoBehaviour
    {
        [Tooltip("Height of the figure, metres")]
        public float height = 1.75f;
        public int port = 9750;

        // name, parent (index into this table or -1), segment, N-pose position relative to the
        // parent as fractions of height (Unity axes: x right, y up, z forward)
        static readonly (string name, int parent, string segment, float x, float y, float z)[] Bones = {
            ("Hips", -1, "Pelvis", 0f, 0.530f, 0f),
            ("Spine", 0, "L3", 0f, 0.090f, 0f),
            ("Chest", 1, "T12", 0f, 0.050f, 0f),
            ("UpperChest", 2, "T8", 0f, 0.060f, 0f),
            ("Neck", 3, "Neck", 0f, 0.100f, 0f),
            ("Head", 4, "Head", 0f, 0.050f, 0f),
            ("RightShoulder", 3, "RightShoulder", 0.020f, 0.070f, 0f),
            ("RightUpperArm", 6, "RightUpperArm", 0.110f, 0.018f, 0f),
            ("RightLowerArm", 7, "RightForeArm", 0f, -0.186f, 0f),
            ("RightHand", 8, "RightHand", 0f, -0.146f, 0f),
            ("LeftShoulder", 3, "LeftShoulder", -0.020f, 0.070f, 0f),
            ("LeftUpperArm", 10, "LeftUpperArm", -0.110f, 0.018f, 0f),
            ("LeftLowerArm", 11, "LeftForeArm", 0f, -0.186f, 0f),
            ("LeftHand", 12, "LeftHand", 0f, -0.146f, 0f),
            ("RightUpperLeg", 0, "RightUpperLeg", 0.050f, 0f, 0f),
            ("RightLowerLeg", 14, "RightLowerLeg", 0f, -0.245f, 0f),
            ("RightFoot", 15, "RightFoot", 0f, -0.246f, 0f),
            ("RightToes", 16, "RightToe", 0f, -0.030f, 0.110f),
            ("LeftUpperLeg", 0, "LeftUpperLeg", -0.050f, 0f, 0f),
            ("LeftLowerLeg", 18, "LeftLowerLeg", 0f, -0.245f, 0f),
            ("LeftFoot", 19, "LeftFoot", 0f, -0.246f, 0f),
            ("LeftToes", 20, "LeftToe", 0f, -0.030f, 0.110f),
        };

        void Awake()
        {
            var made = new Transform[Bones.Length];
            var bindings = new BoneBinding[Bones.Length];
            for (int i = 0; i < Bones.Length; i++)
            {
                var b = Bones[i];
                var bone = new GameObject(b.name).transform;
                bone.parent = b.parent < 0 ? transform : made[b.parent];
                bone.localPosition = new Vector3(b.x, b.y, b.z) * height;
                bone.localRotation = Quaternion.identity;
                made[i] = bone;
                bindings[i] = new BoneBinding { segment = b.segment, bone = bone };
                if (b.parent >= 0)
                {
                    // a capsule from the parent joint to this one, on the parent
                    var stick = GameObject.CreatePrimitive(PrimitiveType.Capsule).transform;
                    stick.parent = made[b.parent];
                    var along = bone.localPosition;
                    stick.localPosition = along * 0.5f;
                    stick.localRotation = Quaternion.FromToRotation(Vector3.up, along);
                    stick.localScale = new Vector3(0.04f, along.magnitude * 0.5f, 0.04f);
                }
            }
            var receiver = gameObject.AddComponent<SuitlinkReceiver>();
            receiver.port = port;
            receiver.subjectHeight = height;
            receiver.restPose = RestPose.NPose;
            receiver.bindings = bindings;
        }
    }
}
