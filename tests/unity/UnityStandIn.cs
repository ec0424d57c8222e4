// A minimal stand-in for the UnityEngine types the receiver's retargeting uses (Vector3,
// Quaternion, Transform with a parent hierarchy, HumanBodyBones, Mathf), so its logic compiles
// and runs under Mono. The math is Unity's: quaternions (x, y, z, w) composed as Hamilton
// products, AngleAxis in degrees, a Transform's world rotation the product of its parents'
// local rotations, its world position its parents' transforms applied in turn (scale 1).
using System;
using System.Collections.Generic;

namespace UnityEngine
{
    public struct Vector3
    {
        public float x, y, z;
        public Vector3(float x, float y, float z) { this.x = x; this.y = y; this.z = z; }
        public static Vector3 zero => new Vector3(0, 0, 0);
        public static Vector3 up => new Vector3(0, 1, 0);
        public static Vector3 forward => new Vector3(0, 0, 1);
        public static Vector3 operator +(Vector3 a, Vector3 b) => new Vector3(a.x + b.x, a.y + b.y, a.z + b.z);
        public static Vector3 operator -(Vector3 a, Vector3 b) => new Vector3(a.x - b.x, a.y - b.y, a.z - b.z);
        public static Vector3 operator *(Vector3 a, float s) => new Vector3(a.x * s, a.y * s, a.z * s);
        public float magnitude => (float)Math.Sqrt(x * x + y * y + z * z);
    }

    public partial struct Quaternion
    {
        public float x, y, z, w;
        public Quaternion(float x, float y, float z, float w) { this.x = x; this.y = y; this.z = z; this.w = w; }
        public static Quaternion identity => new Quaternion(0, 0, 0, 1);

        public static Quaternion operator *(Quaternion a, Quaternion b) => new Quaternion(
            a.w * b.x + a.x * b.w + a.y * b.z - a.z * b.y,
            a.w * b.y - a.x * b.z + a.y * b.w + a.z * b.x,
            a.w * b.z + a.x * b.y - a.y * b.x + a.z * b.w,
            a.w * b.w - a.x * b.x - a.y * b.y - a.z * b.z);

        public static Vector3 operator *(Quaternion q, Vector3 v)
        {
            // v' = q v q*, expanded
            float tx = 2 * (q.y * v.z - q.z * v.y), ty = 2 * (q.z * v.x - q.x * v.z), tz = 2 * (q.x * v.y - q.y * v.x);
            return new Vector3(v.x + q.w * tx + (q.y * tz - q.z * ty),
                               v.y + q.w * ty + (q.z * tx - q.x * tz),
                               v.z + q.w * tz + (q.x * ty - q.y * tx));
        }

        public static Quaternion Inverse(Quaternion q)
        {
            float n = q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w;
            return new Quaternion(-q.x / n, -q.y / n, -q.z / n, q.w / n);
        }

        public static Quaternion AngleAxis(float degrees, Vector3 axis)
        {
            float m = axis.magnitude, h = degrees * (float)Math.PI / 360f, s = (float)Math.Sin(h) / m;
            return new Quaternion(axis.x * s, axis.y * s, axis.z * s, (float)Math.Cos(h));
        }

        public static float Dot(Quaternion a, Quaternion b) => a.x * b.x + a.y * b.y + a.z * b.z + a.w * b.w;

        public static Quaternion Slerp(Quaternion a, Quaternion b, float t)
        {
            float d = Dot(a, b);
            if (d < 0) { b = new Quaternion(-b.x, -b.y, -b.z, -b.w); d = -d; }
            if (d > 0.9995f)
                return Normalize(new Quaternion(a.x + t * (b.x - a.x), a.y + t * (b.y - a.y),
                                                a.z + t * (b.z - a.z), a.w + t * (b.w - a.w)));
            double th = Math.Acos(d), s = Math.Sin(th);
            float wa = (float)(Math.Sin((1 - t) * th) / s), wb = (float)(Math.Sin(t * th) / s);
            return new Quaternion(wa * a.x + wb * b.x, wa * a.y + wb * b.y, wa * a.z + wb * b.z, wa * a.w + wb * b.w);
        }

        public static Quaternion Normalize(Quaternion q)
        {
            float n = (float)Math.Sqrt(Dot(q, q));
            return new Quaternion(q.x / n, q.y / n, q.z / n, q.w / n);
        }
    }

    public static class Mathf
    {
        public static float Max(float a, float b) => Math.Max(a, b);
        public static float Clamp01(float v) => v < 0 ? 0 : v > 1 ? 1 : v;
    }

    public partial class Transform
    {
        public string name;
        Transform parentT;
        public readonly List<Transform> children = new List<Transform>();
        public Quaternion localRotation = Quaternion.identity;
        public Vector3 localPosition = Vector3.zero;

        public Transform(string name, Transform parent) { this.name = name; this.parent = parent; }

        public Transform parent
        {
            get => parentT;
            set { parentT?.children.Remove(this); parentT = value; value?.children.Add(this); }
        }

        public Quaternion rotation
        {
            get => parentT == null ? localRotation : parentT.rotation * localRotation;
            set => localRotation = parentT == null ? value : Quaternion.Inverse(parentT.rotation) * value;
        }

        public Vector3 position
        {
            get => parentT == null ? localPosition : parentT.position + parentT.rotation * localPosition;
            set => localPosition = parentT == null ? value
                : Quaternion.Inverse(parentT.rotation) * (value - parentT.position);
        }

        public Vector3 TransformPoint(Vector3 p) => position + rotation * p;
        public Vector3 InverseTransformPoint(Vector3 p) => Quaternion.Inverse(rotation) * (p - position);
    }

    public enum HumanBodyBones
    {
        Hips = 0, LeftUpperLeg = 1, RightUpperLeg = 2, LeftLowerLeg = 3, RightLowerLeg = 4,
        LeftFoot = 5, RightFoot = 6, Spine = 7, Chest = 8, Neck = 9, Head = 10,
        LeftShoulder = 11, RightShoulder = 12, LeftUpperArm = 13, RightUpperArm = 14,
        LeftLowerArm = 15, RightLowerArm = 16, LeftHand = 17, RightHand = 18,
        LeftToes = 19, RightToes = 20, UpperChest = 54,
    }
}
