// Test harness: parses each datagram file given on the command line with the receiver's own
// parser and prints what it decoded, one line per file (or "ERROR <message>").
using System;
using System.Globalization;
using System.IO;
using System.Linq;
using Suitlink;

static class DatagramCheck
{
    static int Main(string[] args)
    {
        var inv = CultureInfo.InvariantCulture;
        foreach (var path in args)
        {
            var data = File.ReadAllBytes(path);
            try
            {
                var d = NativeDatagram.Parse(data, data.Length);
                var stats = new StreamStats();
                stats.Count(d);
                Console.WriteLine(string.Join(" ", new[] {
                    d.Sequence.ToString(inv), d.DeviceTimeUs.ToString(inv), d.HostTimeUs.ToString(inv),
                    d.Flags.ToString(inv) }
                    .Concat(d.Root.Select(v => v.ToString("R", inv)))
                    .Concat(d.Rotations.Select(v => v.ToString("R", inv)))
                    .Concat(new[] { d.Actor.ToString(inv) })));
            }
            catch (DatagramException e)
            {
                Console.WriteLine("ERROR " + e.Message);
            }
        }
        return 0;
    }
}
