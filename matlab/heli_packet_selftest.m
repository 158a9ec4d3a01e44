function heli_packet_selftest(vector_file)
%HELI_PACKET_SELFTEST  Check heli_pack / heli_unpack against the shared test vector.
%   heli_packet_selftest('heli_packet_vector.txt') packs the vector's
%   measurement fields with heli_pack and compares every byte with the hex
%   that Python (hw.rig.packet.vector_text) wrote, and unpacks the vector's
%   answer with heli_unpack and compares the fields. Errors on a mismatch,
%   prints 'heli_packet_selftest: ok' otherwise. Runs in MATLAB and Octave.
    if nargin < 1
        vector_file = fullfile(fileparts(mfilename('fullpath')), 'heli_packet_vector.txt');
    end
    text = fileread(vector_file);
    lines = strsplit(text, "\n");
    blocks = struct();
    name = '';
    for i = 1:numel(lines)
        ln = strtrim(lines{i});
        if isempty(ln) || ln(1) == '#'
            continue
        end
        parts = strsplit(ln, ' ');
        switch parts{1}
            case 'name'
                name = parts{2};
                blocks.(name) = struct();
            case 'field'
                blocks.(name).(parts{2}) = str2double(parts(3:end));
            case 'hex'
                h = parts{2};
                blocks.(name).bytes = uint8(hex2dec(reshape(h, 2, [])'))';
        end
    end
    m = blocks.measurement;
    got = heli_pack(m.seq, m.flags, m.t, m.meas, m.imu, m.ref);
    if ~isequal(got, m.bytes)
        bad = find(got ~= m.bytes, 1);
        error('heli_packet_selftest:pack', ...
              'heli_pack differs from the vector at byte offset %d (got %d, want %d)', ...
              bad - 1, got(bad), m.bytes(bad));
    end
    a = blocks.answer;
    [seq, status, Vf, Vb, ok] = heli_unpack(a.bytes);
    if ~ok || double(seq) ~= a.seq || double(status) ~= a.status || Vf ~= a.Vf || Vb ~= a.Vb
        error('heli_packet_selftest:unpack', 'heli_unpack does not read the vector answer');
    end
    [~, ~, ~, ~, ok] = heli_unpack(a.bytes(1:31));
    if ok
        error('heli_packet_selftest:short', 'heli_unpack accepted a short answer');
    end
    bad_version = a.bytes;
    bad_version(5) = 2;
    [~, ~, ~, ~, ok] = heli_unpack(bad_version);
    if ok
        error('heli_packet_selftest:version', 'heli_unpack accepted version 2');
    end
    fprintf('heli_packet_selftest: ok\n');
end
