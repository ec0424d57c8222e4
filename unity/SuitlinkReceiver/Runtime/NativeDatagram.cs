// The native suitlink pose datagram (docs/outputs.md), parsed in plain C#: no UnityEngine
// types, so it compiles and is tested outside Unity (tests/unity with Mono's mcs).
using System;

namespace Suitlink
{
    public sealed class DatagramException : Exception
    {
        public DatagramException(string message) : base(message) { }
    }

    public sealed class NativeDatagram
    {
        public const int SegmentCount = 23;
        public const int Size = 412;
        public const byte Version = 1;
        /// Version 2: byte 7 names the actor (suitlink studio's actor id); otherwise as version 1.
        public const byte VersionActor = 2;
        public const byte FlagCalibrated = 1, FlagFromDevice = 2, FlagSensorMissing = 4;

        /// Segment names in datagram order (Xsens MVN's).
        public static readonly string[] Segments = {
            "Pelvis", "L5", "L3", "T12", "T8", "Neck", "Head",
            "RightShoulder", "RightUpperArm", "RightForeArm", "RightHand",
            "LeftShoulder", "LeftUpperArm", "LeftForeArm", "LeftHand",
            "RightUpperLeg", "RightLowerLeg", "RightFoot", "RightToe",
            "LeftUpperLeg", "LeftLowerLeg", "LeftFoot", "LeftToe",
        };

        public uint Sequence;
        public ulong DeviceTimeUs;
        public ulong HostTimeUs;
        public byte Flags;
        public byte Actor;  // 0 for a single suit (version 1)
        public readonly float[] Root = new float[3];            // Unity metres x, y, z
        public readonly float[] Rotations = new float[SegmentCount * 4];  // x, y, z, w each

        static readonly uint[] CrcTable = MakeCrcTable();

        static uint[] MakeCrcTable()
        {
            var t = new uint[256];
            for (uint n = 0; n < 256; n++)
            {
                uint c = n;
                for (int k = 0; k < 8; k++) c = (c & 1) != 0 ? 0xEDB88320u ^ (c >> 1) : c >> 1;
                t[n] = c;
            }
            return t;
        }

        /// CRC-32 as zlib.crc32 computes it (the protocol's polynomial).
        public static uint Crc32(byte[] data, int offset, int count)
        {
            uint c = 0xFFFFFFFFu;
            for (int i = offset; i < offset + count; i++) c = CrcTable[(c ^ data[i]) & 0xFF] ^ (c >> 8);
            return c ^ 0xFFFFFFFFu;
        }

        static uint U32(byte[] b, int o) => (uint)(b[o] | b[o + 1] << 8 | b[o + 2] << 16 | b[o + 3] << 24);
        static ulong U64(byte[] b, int o) => U32(b, o) | (ulong)U32(b, o + 4) << 32;
        static float F32(byte[] b, int o)
        {
            if (!BitConverter.IsLittleEndian)
            {
                var tmp = new[] { b[o + 3], b[o + 2], b[o + 1], b[o] };
                return BitConverter.ToSingle(tmp, 0);
            }
            return BitConverter.ToSingle(b, o);
        }

        /// Parse and validate one datagram; throws DatagramException saying what is wrong.
        public static NativeDatagram Parse(byte[] data, int length)
        {
            if (length != Size) throw new DatagramException($"datagram of {length} bytes, expected {Size}");
            if (data[0] != 'S' || data[1] != 'L' || data[2] != 'K' || data[3] != '1')
                throw new DatagramException("bad magic");
            uint crc = U32(data, Size - 4);
            if (Crc32(data, 0, Size - 4) != crc) throw new DatagramException("CRC mismatch");
            if (data[4] != Version && data[4] != VersionActor)
                throw new DatagramException($"version {data[4]} is not understood");
            int count = data[4] == VersionActor ? data[6] : data[6] | data[7] << 8;
            if (count != SegmentCount) throw new DatagramException($"{count} segments, expected {SegmentCount}");
            var d = new NativeDatagram
            {
                Flags = data[5],
                Actor = data[4] == VersionActor ? data[7] : (byte)0,
                Sequence = U32(data, 8),
                DeviceTimeUs = U64(data, 12),
                HostTimeUs = U64(data, 20),
            };
            for (int i = 0; i < 3; i++) d.Root[i] = F32(data, 28 + 4 * i);
            for (int i = 0; i < SegmentCount * 4; i++) d.Rotations[i] = F32(data, 40 + 4 * i);
            return d;
        }
    }

    /// Loss and rate bookkeeping for the receiver's overlay, also plain C#.
    public sealed class StreamStats
    {
        public long Received, Lost, Invalid, Reordered;
        uint? next;

        public void Count(NativeDatagram d)
        {
            Received++;
            if (next.HasValue)
            {
                uint gap = d.Sequence - next.Value;
                if (gap < 0x80000000u) Lost += gap; else Reordered++;
            }
            next = d.Sequence + 1;
        }
    }
}
