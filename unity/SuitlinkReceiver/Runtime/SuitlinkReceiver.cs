// Drives a humanoid avatar's bones from suitlink's native UDP datagrams (docs/outputs.md).
// Receives on a background thread, validates every datagram, keeps only the newest, and drives
// the bones on the main thread (LateUpdate by default, after the Animator) through
// PoseRetargeter: relative to each bone's rest rotation, so any bind pose and rig works.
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
        [Tooltip("The actor this avatar shows (suitlink studio's actor id, 1, 2, ...); -1: whoever sends. Several avatars can listen on one port, one actor each")]
        public int actor = -1;
        [Tooltip("0: none; otherwise the fraction of the way to the new pose each frame")]
        [Range(0f, 1f)] public float smoothing = 0f;
        [Tooltip("Move the hips with the root position (scaled by the avatar's hips height)")]
        public bool applyRootPosition = true;
        [Tooltip("The subject's height in metres (suitlink host --height): scales the root's steps")]
        public float subjectHeight = 1.75f;
        [Tooltip("The pose the avatar's bind pose is in: N-pose (arms down) or T-pose (arms out, VRM)")]
        public RestPose restPose = RestPose.NPose;
        [Tooltip("Apply in LateUpdate, after the Animator, so an animation controller does not overwrite the pose")]
        public bool applyInLateUpdate = true;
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

        PoseRetargeter retargeter;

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
                var bone = PoseRetargeter.Humanoid[i];
                if (bone == null) continue;
                var t = animator.GetBoneTransform(bone.Value);
                if (t != null) list.Add(new BoneBinding { segment = NativeDatagram.Segments[i], bone = t });
            }
            bindings = list.ToArray();
            retargeter = null;
        }

        /// Record every bound bone's rest rotation from the avatar as it stands now (its bind
        /// pose, in the pose restPose names); done by itself before the first pose is applied.
        [ContextMenu("Capture rest pose")]
        public void CaptureRest()
        {
            var bones = new Transform[NativeDatagram.SegmentCount];
            foreach (var b in bindings)
            {
                int i = Array.IndexOf(NativeDatagram.Segments, b.segment);
                if (i >= 0) bones[i] = b.bone;
            }
            retargeter = new PoseRetargeter(transform, bones) { SubjectPelvisHeightM = 0.53f * subjectHeight };
            retargeter.CaptureRest(restPose);
        }

        void OnEnable()
        {
            if (bindings.Length == 0) SelfBind();
            if (retargeter == null) CaptureRest();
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
                    if (actor >= 0 && d.Actor != actor) continue;  // another avatar's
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
            if (Time.time - lastRateTime >= 1f)
            {
                RateHz = (stats.Received - countAtLastRate) / (Time.time - lastRateTime);
                countAtLastRate = (int)stats.Received;
                lastRateTime = Time.time;
            }
            if (!applyInLateUpdate) ApplyLatest();
        }

        void LateUpdate()
        {
            if (applyInLateUpdate) ApplyLatest();
        }

        void ApplyLatest()
        {
            NativeDatagram d;
            lock (gate) { d = latest; }
            if (d == null) return;
            long nowUs = DateTimeOffset.UtcNow.ToUnixTimeMilliseconds() * 1000;
            LatencyMs = (nowUs - (long)d.HostTimeUs) / 1000f;
            if (retargeter == null) CaptureRest();
            retargeter.Apply(d.Rotations, d.Root, applyRootPosition, 1f - smoothing);
        }

        void OnGUI()
        {
            GUI.Label(new Rect(10, 10, 420, 22),
                $"suitlink {RateHz:F0} Hz  lost {Lost}  invalid {Invalid}  latency {LatencyMs:F1} ms");
        }
    }
}
