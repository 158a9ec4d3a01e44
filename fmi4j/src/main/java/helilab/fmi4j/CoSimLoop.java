package helilab.fmi4j;

import java.io.BufferedReader;
import java.io.File;
import java.io.FileReader;
import java.io.IOException;
import java.util.ArrayList;
import java.util.List;
import java.util.Locale;

import no.ntnu.ihb.fmi4j.importer.fmi2.CoSimulationSlave;
import no.ntnu.ihb.fmi4j.importer.fmi2.Fmu;
import no.ntnu.ihb.fmi4j.modeldescription.variables.ModelVariables;

/**
 * A closed loop of two FMUs with FMI4j: helilab's plant FMU and an exported
 * controller FMU (heli-ctrl export --fmu), stepped in sequence at the
 * controller period: read the plant's encoder angles, set them and the
 * references on the controller, doStep the controller, set its Vf, Vb on the
 * plant, doStep the plant. Prints time, Vf, Vb and the plant's true states
 * as CSV, one row per step (the command computed at that time).
 *
 * <p>Usage: {@code CoSimLoop <plant.fmu> <ctrl.fmu> <references.csv> <dt> [name=value ...]}
 * (references: one "p_ref,e_dot_ref,lambda_ref,e_ref" row per step; name=value
 * pairs are plant parameters or initial states set before initialization).
 *
 * <p>Exit 0 ok, 1 an FMI call failed, 2 bad usage.
 */
public final class CoSimLoop {
    private static final String[] ENC = {"p", "e", "lambda"};
    private static final String[] ENC_IN = {"enc_p", "enc_e", "enc_lambda"};
    private static final String[] REF_IN = {"p_ref", "e_dot_ref", "lambda_ref", "e_ref"};
    private static final String[] STATES = {"x_p", "x_p_dot", "x_e", "x_e_dot", "x_lambda",
        "x_lambda_dot"};

    private CoSimLoop() {
    }

    public static void main(String[] args) throws IOException {
        System.setProperty("com.sun.xml.bind.v2.bytecode.ClassTailor.noOptimize", "true");
        if (args.length < 4) {
            System.err.println("usage: CoSimLoop <plant.fmu> <ctrl.fmu> <references.csv> <dt> "
                    + "[name=value ...]");
            System.exit(2);
        }
        List<double[]> refs = readRows(new File(args[2]), 4);
        System.exit(run(new File(args[0]), new File(args[1]), refs,
                Double.parseDouble(args[3]), args));
    }

    private static List<double[]> readRows(File f, int width) throws IOException {
        List<double[]> rows = new ArrayList<>();
        try (BufferedReader r = new BufferedReader(new FileReader(f))) {
            String line;
            while ((line = r.readLine()) != null) {
                line = line.trim();
                if (line.isEmpty() || line.startsWith("#")) {
                    continue;
                }
                String[] p = line.split(",");
                double[] row = new double[width];
                for (int i = 0; i < width; i++) {
                    row[i] = Double.parseDouble(p[i]);
                }
                rows.add(row);
            }
        }
        return rows;
    }

    private static long[] vrs(ModelVariables vars, String[] names) {
        long[] out = new long[names.length];
        for (int i = 0; i < names.length; i++) {
            out[i] = vars.getValueReference(names[i]);
        }
        return out;
    }

    private static int run(File plantFile, File ctrlFile, List<double[]> refs, double dt,
                           String[] args) throws IOException {
        try (Fmu plantFmu = Fmu.from(plantFile); Fmu ctrlFmu = Fmu.from(ctrlFile)) {
            CoSimulationSlave plant = plantFmu.asCoSimulationFmu().newInstance("plant");
            CoSimulationSlave ctrl = ctrlFmu.asCoSimulationFmu().newInstance("ctrl");
            ModelVariables pv = plant.getModelVariables();
            ModelVariables cv = ctrl.getModelVariables();
            long[] enc = vrs(pv, ENC);
            long[] states = vrs(pv, STATES);
            long[] u = {pv.getValueReference("Vf"), pv.getValueReference("Vb")};
            long[] encIn = vrs(cv, ENC_IN);
            long[] refIn = vrs(cv, REF_IN);
            long[] uOut = {cv.getValueReference("Vf"), cv.getValueReference("Vb")};
            if (!plant.setupExperiment(0.0, 0.0, 0.0) || !ctrl.setupExperiment(0.0, 0.0, 0.0)) {
                return fail("setupExperiment");
            }
            for (int a = 4; a < args.length; a++) {
                String[] kv = args[a].split("=", 2);
                if (!plant.writeReal(new long[] {pv.getValueReference(kv[0])},
                        new double[] {Double.parseDouble(kv[1])}).isOK()) {
                    return fail("writeReal " + kv[0]);
                }
            }
            if (!plant.enterInitializationMode() || !plant.exitInitializationMode()
                    || !ctrl.enterInitializationMode() || !ctrl.exitInitializationMode()) {
                return fail("initialization");
            }
            StringBuilder out = new StringBuilder("time,Vf,Vb");
            for (String n : STATES) {
                out.append(',').append(n);
            }
            out.append('\n');
            double[] angles = new double[3];
            double[] cmd = new double[2];
            double[] x = new double[STATES.length];
            double t = 0.0;
            for (int k = 0; k < refs.size(); k++) {
                t = k * dt;
                plant.readReal(enc, angles);
                plant.readReal(states, x);
                if (!ctrl.writeReal(encIn, angles).isOK()
                        || !ctrl.writeReal(refIn, refs.get(k)).isOK()) {
                    return fail("writeReal controller inputs");
                }
                if (!ctrl.doStep(t, dt)) {
                    return fail("controller doStep");
                }
                ctrl.readReal(uOut, cmd);
                if (!plant.writeReal(u, cmd).isOK() || !plant.doStep(t, dt)) {
                    return fail("plant doStep");
                }
                out.append(String.format(Locale.ROOT, "%.17g,%.17g,%.17g", t, cmd[0], cmd[1]));
                for (double v : x) {
                    out.append(',').append(String.format(Locale.ROOT, "%.17g", v));
                }
                out.append('\n');
            }
            System.out.print(out);
            plant.terminate();
            ctrl.terminate();
            plant.close();
            ctrl.close();
        }
        return 0;
    }

    private static int fail(String what) {
        System.err.println("CoSimLoop: " + what + " failed");
        return 1;
    }
}
