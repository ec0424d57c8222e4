// Test harness: builds the rig described in a text file (one bone per line: name, parent index
// or -1, segment index or -1, local position x y z, local rotation x y z w; the first line is
// the avatar's root object), captures its rest pose ("npose" or "tpose") with the subject's
// pelvis height (metres) given, then drives it with each datagram file through the receiver's
// PoseRetargeter and prints every bone's world rotation and position, one line per bone.
using System;
using System.Collections.Generic;
using System.Globalization;
using System.IO;
using Suitlink;
using UnityEngine;

static class RetargetCheck
{
    static int Main(string[] args)
    {
        var inv = CultureInfo.InvariantCulture;
        var rig = new List<Transform>();  // the first line is the avatar's root object
        var bones = new Transform[NativeDatagram.SegmentCount];
        foreach (var line in File.ReadAllLines(args[0]))
        {
            var v = line.Split(' ');
            int parent = int.Parse(v[1], inv), segment = int.Parse(v[2], inv);
            var f = new float[7];
            for (int k = 0; k < 7; k++) f[k] = float.Parse(v[3 + k], inv);
            var t = new Transform(v[0], parent < 0 ? null : rig[parent])
            {
                localPosition = new Vector3(f[0], f[1], f[2]),
                localRotation = new Quaternion(f[3], f[4], f[5], f[6]),
            };
            rig.Add(t);
            if (segment >= 0) bones[segment] = t;
        }
        var retarget = new PoseRetargeter(rig[0], bones) { SubjectPelvisHeightM = float.Parse(args[2], inv) };
        retarget.CaptureRest(args[1] == "tpose" ? RestPose.TPose : RestPose.NPose);
        for (int a = 3; a < args.Length; a++)
        {
            var data = File.ReadAllBytes(args[a]);
            var d = NativeDatagram.Parse(data, data.Length);
            retarget.Apply(d.Rotations, d.Root, true);
            foreach (var t in rig)
            {
                var q = t.rotation;
                var p = t.position;
                Console.WriteLine(string.Join(" ", new[] { t.name,
                    q.x.ToString("R", inv), q.y.ToString("R", inv), q.z.ToString("R", inv), q.w.ToString("R", inv),
                    p.x.ToString("R", inv), p.y.ToString("R", inv), p.z.ToString("R", inv) }));
            }
        }
        return 0;
    }
}
