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
 * Loads a helilab plant FMU with FMI4j, sets parameters and initial states,
 * steps it in Co-Simulation with the inputs of a CSV file (one "Vf,Vb" row
 * per step, held over the step) and prints the outputs and states as CSV.
 *
 * <p>Usage: {@code RunFmu <fmu> <inputs.csv> <dt> [name=value ...]}
 *
 * <p>Exit 0 ok, 1 an FMI call failed, 2 bad usage.
 */
public final class RunFmu {
    private static final String[] OUTPUTS = {"p", "p_dot", "e", "e_dot", "lambda", "lambda_dot"};

    private RunFmu() {
    }

    public static void main(String[] args) throws IOException {
        // fmi-md's JAXB runtime injects classes through sun.misc.Unsafe.defineClass,
        // which Java 17 removed: use its reflective (unoptimized) accessors instead
        System.setProperty("com.sun.xml.bind.v2.bytecode.ClassTailor.noOptimize", "true");
        if (args.length < 3) {
            System.err.println("usage: RunFmu <fmu> <inputs.csv> <dt> [name=value ...]");
            System.exit(2);
        }
        File fmuFile = new File(args[0]);
        List<double[]> inputs = readInputs(new File(args[1]));
        double dt = Double.parseDouble(args[2]);
        int status = run(fmuFile, inputs, dt, args);
        System.exit(status);
    }

    private static List<double[]> readInputs(File f) throws IOException {
        List<double[]> rows = new ArrayList<>();
        try (BufferedReader r = new BufferedReader(new FileReader(f))) {
            String line;
            while ((line = r.readLine()) != null) {
                line = line.trim();
                if (line.isEmpty() || line.startsWith("#")) {
                    continue;
                }
                String[] p = line.split(",");
                rows.add(new double[] {Double.parseDouble(p[0]), Double.parseDouble(p[1])});
            }
        }
        return rows;
    }

    private static int run(File fmuFile, List<double[]> inputs, double dt, String[] args)
            throws IOException {
        try (Fmu fmu = Fmu.from(fmuFile)) {
            CoSimulationSlave slave = fmu.asCoSimulationFmu().newInstance("fmi4j");
            ModelVariables vars = slave.getModelVariables();
            List<String> stateNames = new ArrayList<>();
            for (String n : new String[] {"x_p", "x_p_dot", "x_e", "x_e_dot", "x_lambda",
                "x_lambda_dot", "x_vf", "x_vb"}) {
                if (vars.getByNameOrNull(n) != null) {
                    stateNames.add(n);
                }
            }
            long[] vrOut = new long[OUTPUTS.length + stateNames.size()];
            for (int i = 0; i < OUTPUTS.length; i++) {
                vrOut[i] = vars.getValueReference(OUTPUTS[i]);
            }
            for (int i = 0; i < stateNames.size(); i++) {
                vrOut[OUTPUTS.length + i] = vars.getValueReference(stateNames.get(i));
            }
            long[] vrIn = {vars.getValueReference("Vf"), vars.getValueReference("Vb")};

            if (!slave.setupExperiment(0.0, 0.0, 0.0)) {
                return fail(slave, "setupExperiment");
            }
            // parameters and initial states, before initialization
            for (int a = 3; a < args.length; a++) {
                String[] kv = args[a].split("=", 2);
                long vr = vars.getValueReference(kv[0]);
                if (!slave.writeReal(new long[] {vr},
                        new double[] {Double.parseDouble(kv[1])}).isOK()) {
                    return fail(slave, "writeReal " + kv[0]);
                }
            }
            if (!slave.enterInitializationMode() || !slave.exitInitializationMode()) {
                return fail(slave, "initialization");
            }
            StringBuilder out = new StringBuilder("time");
            for (String n : OUTPUTS) {
                out.append(',').append(n);
            }
            for (String n : stateNames) {
                out.append(',').append(n);
            }
            out.append('\n');
            double[] values = new double[vrOut.length];
            double t = 0.0;
            row(out, slave, vrOut, values, t);
            for (double[] u : inputs) {
                if (!slave.writeReal(vrIn, u).isOK()) {
                    return fail(slave, "writeReal inputs");
                }
                if (!slave.doStep(t, dt)) {
                    return fail(slave, "doStep");
                }
                t += dt;
                row(out, slave, vrOut, values, t);
            }
            System.out.print(out);
            slave.terminate();
            slave.close();
        }
        return 0;
    }

    private static void row(StringBuilder out, CoSimulationSlave slave, long[] vr,
                            double[] values, double t) {
        slave.readReal(vr, values);
        out.append(String.format(Locale.ROOT, "%.17g", t));
        for (double v : values) {
            out.append(',').append(String.format(Locale.ROOT, "%.17g", v));
        }
        out.append('\n');
    }

    private static int fail(CoSimulationSlave slave, String what) {
        System.err.println("RunFmu: " + what + " failed (" + slave.getLastStatus() + ")");
        return 1;
    }
}
