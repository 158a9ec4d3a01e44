<?xml version="1.0" encoding="UTF-8"?>
<!-- An importer of helilab's FMU that is not written in Python: FMI4j (JNI).
     Build and run:  mvn -q -f fmi4j/pom.xml package
                     java -jar fmi4j/target/heli-fmi4j-0.1.0-jar-with-dependencies.jar \
                          heli.fmu inputs.csv 0.002 J_p=0.05 x_e=0.0
     tests/fmu/test_fmi4j.py does exactly this and compares with hw.sim. -->
<project xmlns="http://maven.apache.org/POM/4.0.0"
         xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
         xsi:schemaLocation="http://maven.apache.org/POM/4.0.0 http://maven.apache.org/xsd/maven-4.0.0.xsd">
  <modelVersion>4.0.0</modelVersion>
  <groupId>helilab</groupId>
  <artifactId>heli-fmi4j</artifactId>
  <version>0.1.0</version>
  <packaging>jar</packaging>

  <properties>
    <maven.compiler.release>17</maven.compiler.release>
    <project.build.sourceEncoding>UTF-8</project.build.sourceEncoding>
    <fmi4j.version>0.38.0</fmi4j.version>
    <!-- where the build goes: the test passes a temporary directory, so nothing
         is built inside the checkout -->
    <heli.build.dir>${project.basedir}/target</heli.build.dir>
  </properties>

  <dependencies>
    <dependency>
      <groupId>info.laht.fmi4j</groupId>
      <artifactId>fmi-import</artifactId>
      <version>${fmi4j.version}</version>
    </dependency>
    <!-- fmi-import declares the Kotlin runtime as runtime-scoped; its types appear in
         the API (ModelVariables), so javac needs it at compile time too -->
    <dependency>
      <groupId>org.jetbrains.kotlin</groupId>
      <artifactId>kotlin-stdlib-jdk8</artifactId>
      <version>1.7.10</version>
    </dependency>
  </dependencies>

  <build>
    <directory>${heli.build.dir}</directory>
    <plugins>
      <plugin>
        <groupId>org.apache.maven.plugins</groupId>
        <artifactId>maven-compiler-plugin</artifactId>
        <version>3.11.0</version>
      </plugin>
      <plugin>
        <groupId>org.apache.maven.plugins</groupId>
        <artifactId>maven-assembly-plugin</artifactId>
        <version>3.6.0</version>
        <configuration>
          <descriptorRefs>
            <descriptorRef>jar-with-dependencies</descriptorRef>
          </descriptorRefs>
          <archive>
            <manifest>
              <mainClass>helilab.fmi4j.RunFmu</mainClass>
            </manifest>
          </archive>
        </configuration>
        <executions>
          <execution>
            <phase>package</phase>
            <goals>
              <goal>single</goal>
            </goals>
          </execution>
        </executions>
      </plugin>
    </plugins>
  </build>
</project>
