function [seq, status, Vf, Vb, ok] = heli_unpack(bytes)
%HELI_UNPACK  The helilab rig answer datagram (version 1, 32 bytes).
%   [seq, status, Vf, Vb, ok] = heli_unpack(bytes): bytes is uint8 with 32
%   elements: magic 'HELI' (uint32), version 1 (uint16), kind 2 (uint16), seq
%   (uint32, the measurement answered), status (uint32), Vf, Vb (double, V),
%   little-endian. ok is false (and seq, status, Vf, Vb zero) when the bytes
%   are not a valid answer: wrong size, magic, version or kind, or non-finite
%   voltages. Use Vf, Vb only when ok and seq equals the seq just sent.
%
%   Status: bits 0-7 the fallback level (255 = safe voltages), 256
%   V_CLIPPED, 512 REF_CLIPPED, 1024 GAP, 2048 SAFE, 4096 STOP (hold these
%   voltages, the server stops), 8192 RESTARTED (controllers started afresh). Layout: docs/rig-bridge.md.
    seq = uint32(0); status = uint32(0); Vf = 0; Vb = 0; ok = false;
    bytes = uint8(bytes(:)');
    if numel(bytes) ~= 32
        return
    end
    magic = from_le(bytes(1:4), 'uint32');
    version = from_le(bytes(5:6), 'uint16');
    kind = from_le(bytes(7:8), 'uint16');
    if magic ~= uint32(1229735240) || version ~= 1 || kind ~= 2
        return
    end
    v = from_le(bytes(17:32), 'double');
    if ~all(isfinite(v))
        return
    end
    seq = from_le(bytes(9:12), 'uint32');
    status = from_le(bytes(13:16), 'uint32');
    Vf = v(1);
    Vb = v(2);
    ok = true;
end

function x = from_le(b, type)
%FROM_LE  Values of the given type from little-endian bytes.
    x = typecast(b, type);
    [~, ~, endian] = computer;
    if endian == 'B'
        x = swapbytes(x);
    end
end
