// Drives a humanoid avatar's bones from suitlink's native UDP datagrams (docs/outputs.md).
// Receives on a background thread, validates every datagram, keeps only the newest, and applies
// the 23 local rotations in Update on the main thread.
using System;
using System.Net;
using System.Net.Sockets;
using System.Threading;
using UnityEngine;

namespace Suitlink
{
    [Serializable]
    public class BoneBinding
    {
        public string segment;   // one of NativeDatagram.Segments
        public Transform bone;   // the avatar's bone it drives
    }

    public class SuitlinkReceiver : MonoBehaviour
    {
        [Tooltip("UDP port the daemon sends to (suitlink host --udp HOST:PORT)")]
        public int port = 9750;
        [Tooltip("0: none; otherwise the fraction of the way to the new pose each frame")]
        [Range(0f, 1f)] public float smoothing = 0f;
        [Tooltip("Move the hips with the root position")]
        public bool applyRootPosition = false;
        public Animator animator;
        public BoneBinding[] bindings = new BoneBinding[0];

        public long Received => stats.Received;
        public long Lost => stats.Lost;
        public long Invalid => stats.Invalid;
        public float RateHz { get; private set; }
        public float LatencyMs { get; private set; }
        public string LastError { get; private set; } = "";

        readonly StreamStats stats = new StreamStats();
        readonly object gate = new object();
        NativeDatagram latest;
        Thread thread;
        UdpClient client;
        volatile bool running;
        int countAtLastRate;
        float lastRateTime;

        static readonly HumanBodyBones?[] Humanoid = {
            HumanBodyBones.Hips, null, HumanBodyBones.Spine, HumanBodyBones.Chest,
            HumanBodyBones.UpperChest, HumanBodyBones.Neck, HumanBodyBones.Head,
            HumanBodyBones.RightShoulder, HumanBodyBones.RightUpperArm, HumanBodyBones.RightLowerArm,
            HumanBodyBones.RightHand, HumanBodyBones.LeftShoulder, HumanBodyBones.LeftUpperArm,
            HumanBodyBones.LeftLowerArm, HumanBodyBones.LeftHand, HumanBodyBones.RightUpperLeg,
            HumanBodyBones.RightLowerLeg, HumanBodyBones.RightFoot, HumanBodyBones.RightToes,
            HumanBodyBones.LeftUpperLeg, HumanBodyBones.LeftLowerLeg, HumanBodyBones.LeftFoot,
            HumanBodyBones.LeftToes,
        };

        /// Bind the 23 segments to the Animator's humanoid bones (the "Self-binding bones"
        /// button of the inspector calls this).
        [ContextMenu("Self-binding bones")]
        public void SelfBind()
        {
            if (animator == null) animator = GetComponent<Animator>();
            if (animator == null || !animator.isHuman)
            {
                Debug.LogWarning("suitlink: no humanoid Animator; fill the bindings list by hand");
                return;
            }
            var list = new System.Collections.Generic.List<BoneBinding>();
            for (int i = 0; i < NativeDatagram.SegmentCount; i++)
            {
                if (Humanoid[i] == null) continue;
                var t = animator.GetBoneTransform(Humanoid[i].Value);
                if (t != null) list.Add(new BoneBinding { segment = NativeDatagram.Segments[i], bone = t });
            }
            bindings = list.ToArray();
        }

        void OnEnable()
        {
            if (bindings.Length == 0) SelfBind();
            client = new UdpClient(new IPEndPoint(IPAddress.Any, port));
            running = true;
            thread = new Thread(Receive) { IsBackground = true, Name = "suitlink receiver" };
            thread.Start();
        }

        void OnDisable()
        {
            running = false;
            client?.Close();
            thread?.Join(200);
        }

        void Receive()
        {
            var from = new IPEndPoint(IPAddress.Any, 0);
            while (running)
            {
                byte[] data;
                try { data = client.Receive(ref from); }
                catch (SocketException) { if (running) continue; return; }
                catch (ObjectDisposedException) { return; }
                try
                {
                    var d = NativeDatagram.Parse(data, data.Length);
                    lock (gate) { stats.Count(d); latest = d; }
                }
                catch (DatagramException e)
                {
                    lock (gate) { stats.Invalid++; LastError = e.Message; }
                }
            }
        }

        void Update()
        {
            NativeDatagram d;
            lock (gate) { d = latest; }
            if (d == null) return;
            long nowUs = DateTimeOffset.UtcNow.ToUnixTimeMilliseconds() * 1000;
            LatencyMs = (nowUs - (long)d.HostTimeUs) / 1000f;
            if (Time.time - lastRateTime >= 1f)
            {
                RateHz = (stats.Received - countAtLastRate) / (Time.time - lastRateTime);
                countAtLastRate = (int)stats.Received;
                lastRateTime = Time.time;
            }
            foreach (var b in bindings)
            {
                int i = Array.IndexOf(NativeDatagram.Segments, b.segment);
                if (i < 0 || b.bone == null) continue;
                var r = d.Rotations;
                var q = new Quaternion(r[4 * i], r[4 * i + 1], r[4 * i + 2], r[4 * i + 3]);
                b.bone.localRotation = smoothing > 0f
                    ? Quaternion.Slerp(b.bone.localRotation, q, 1f - smoothing) : q;
                if (i == 0 && applyRootPosition)
                    b.bone.localPosition = new Vector3(d.Root[0], d.Root[1], d.Root[2]);
            }
        }

        void OnGUI()
        {
            GUI.Label(new Rect(10, 10, 420, 22),
                $"suitlink {RateHz:F0} Hz  lost {Lost}  invalid {Invalid}  latency {LatencyMs:F1} ms");
        }
    }
}
